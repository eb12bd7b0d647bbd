"""The report of a run: built from the nodes' results beside the offline twin, as an object
(:class:`RunReport`), as JSON (``hil run --json``) and as text (``hil run``)."""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import gammaincinv

from hil_suspension.canlog.record import buffer_note
from hil_suspension.dbc import Contract, EcuMode
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import one_line
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.ecu.diag.summary import diag_line
from hil_suspension.ecu.late import describe_late_sets
from hil_suspension.ecu.estimator import CHI2_1_MEDIAN, QUANTITIES, verdict
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.config import DEFAULT_SETTLE_S, PlantConfig
from hil_suspension.plant.faults import fault_outcomes
from hil_suspension.plant.road import make_road
from hil_suspension.runtime import BusConfig
from hil_suspension.runtime.canbits import format_bus_load
from hil_suspension.runtime.rt import format_rt
from hil_suspension.runtime.timing import format_summary
from hil_suspension.sim.offline import run_offline

#: seconds of estimator convergence left out of the estimator error: the run's settle time's
#: default, which the vehicle metrics leave out too (``hil run --settle``, PlantConfig.settle)
ESTIMATOR_SETTLE_S = DEFAULT_SETTLE_S


class ReportError(HilError, RuntimeError):
    """A report that cannot be read (no run finished in that folder)."""


def answered_steps(send_time_ns: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """For each ECU record time, the latest plant step *sent* before it (-1: none).

    Real-time steps the plant skipped (missed periods) were never sent (send time 0) and are
    left out, so the search runs over sorted times only."""
    sent = np.flatnonzero(np.asarray(send_time_ns) > 0)
    pos = np.searchsorted(np.asarray(send_time_ns)[sent], t_ns, side="right") - 1
    return np.where(pos >= 0, sent[np.maximum(pos, 0)], -1)


def matched_cycles(plant: Any, ecu: Any, dt: float, settle: float) -> tuple[np.ndarray, np.ndarray]:
    """The ECU records that used a sensor set of a plant step after ``settle`` s: their indices in
    the records, and that step (the latest sent before the command whose counter matches; both
    nodes stamp with the same monotonic clock)."""
    counter = ecu["counter"]
    used = np.flatnonzero(counter >= 0)
    j = answered_steps(plant["send_time_ns"], ecu["time_ns"][used])
    j = j - ((j - counter[used].astype(int)) & 0xF)
    ok = j >= int(round(settle / dt))
    return used[ok], j[ok]


def estimator_error(plant: Any, ecu: Any, dt: float, settle: float = ESTIMATOR_SETTLE_S,
                    matched: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """RMS estimate error relative to the true RMS, matched step by step (:func:`matched_cycles`).

    Over the cycles the ECU's records kept (all of them unless the run
    was longer than its ``capacity``: then the last ones, see the report's ``ecu.records``);
    ``matched`` counts the cycles used (the argument: :func:`matched_cycles`' result, when the caller
    has it already).
    """
    truth = plant["truth"]  # (4, steps)
    idx, j = matched if matched is not None else matched_cycles(plant, ecu, dt, settle)
    names = ["body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear"]
    if not idx.size:
        return {"matched": 0, "settle_s": settle}
    e = ecu["estimate"][idx].T - truth[:, j]
    out: dict[str, Any] = {"matched": int(idx.size), "settle_s": settle}
    for i, n in enumerate(names):
        true_rms = float(np.sqrt(np.mean(truth[i, j] ** 2)))
        err_rms = float(np.sqrt(np.mean(e[i] ** 2)))
        out[n] = {"error_rms": err_rms, "true_rms": true_rms, "relative": err_rms / true_rms if true_rms else None}
    return out


#: the truth frames' signal of each estimated quantity (front; the rear ends in _R)
_TRUTH_SIGNAL = {"body_vel": "TRUTH_BODY_VEL", "wheel_vel": "TRUTH_WHEEL_VEL", "tire_deflection": "TRUTH_TIRE_DEFL",
                 "susp_deflection": "TRUTH_SUSP_DEFL"}


def estimator_nees(plant: Any, ecu: Any, covariance: Mapping[str, Any] | None, dt: float, contract: Contract,
                   settle: float = ESTIMATOR_SETTLE_S, alpha: float = 0.05,
                   matched: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """NEES of the ECU's estimates against the plant's truth frames, after ``settle`` s.

    At each plant step that sent ``PLANT_TRUTH_F/R`` (every ``cycle time / dt`` steps) and whose sensor set
    an ECU cycle used (:func:`matched_cycles`), the error ``e`` of the estimated quantities
    (:data:`~ecu.estimator.QUANTITIES`: body and wheel velocity, tyre and suspension deflection per axle)
    against the truth as the frames carry it (the plant's value rounded to the signal's resolution) gives
    ``NEES = e' C^-1 e`` with ``C`` the filter's covariance of those quantities (the ECU report's
    ``estimator_covariance``: ``C P C'`` of the steady-state posterior) plus the truth's quantisation
    ``lsb^2/12`` (``quantisation_share``: its largest share of a variance, well under 1 %).  For a
    consistent filter the mean NEES lies in ``chi2.ppf([a/2, 1-a/2], N d) / N`` (``d`` quantities).

    The estimate errors are correlated from one truth frame to the next (unlike the innovations), so
    these bounds assume more independent samples than there are: a ratio just outside them is weak
    evidence; the ``ratio`` (mean NEES / d, per quantity ``mean e_i^2 / C_ii``) is the measure to read.
    ``matched`` 0 (and ``reason``) when the results lack the records or the run is too short.
    """
    base: dict[str, Any] = {"matched": 0, "settle_s": settle}
    if covariance is None or "deflection" not in ecu:
        return {**base, "reason": "the ECU results have no deflection estimates or covariance (an older ECU)"}
    names = list(covariance["quantities"])
    if names != list(QUANTITIES):
        return {**base, "reason": f"unknown estimate quantities {names}"}
    idx, j = matched if matched is not None else matched_cycles(plant, ecu, dt, settle)
    frame = j % max(1, round(contract.cycle_time_s("PLANT_TRUTH_F") / dt)) == 0
    idx, j = idx[frame], j[frame]
    if not idx.size:  # a run not longer than the settle time: the estimator error says so already
        return base
    lsb = np.array([contract.signal_resolution(f"{_TRUTH_SIGNAL[q]}_{axle[0].upper()}")
                    for q, axle in (n.rsplit("_", 1) for n in names)])  # body_vel_front: TRUTH_BODY_VEL_F
    truth = np.stack([np.round(plant[f"out_{n}"][j] / q) * q for n, q in zip(names, lsb)], axis=1)
    est = np.hstack([ecu["estimate"], ecu["deflection"]])[idx]
    e = est - truth
    quant = lsb ** 2 / 12
    C = np.asarray(covariance["covariance"]) + np.diag(quant)
    nees = np.einsum("ki,ij,kj->k", e, np.linalg.inv(C), e)
    n, d = int(idx.size), len(names)
    mean = float(nees.mean())
    # chi2.ppf(q, k) = 2 gammaincinv(k/2, q), as scipy.stats computes it (scipy.stats itself costs
    # about a second of start-up, most of it building its docstrings)
    lo, hi = (float(b) for b in 2 * gammaincinv(n * d / 2, [alpha / 2, 1 - alpha / 2]) / n)
    word, pct, text = verdict(mean / d, lo / d, hi / d, "estimate error")
    per = np.mean(e ** 2, axis=0) / np.diag(C)
    return {**base, "matched": n, "dof": d, "nees_mean": mean, "nees_mean_bounds": [lo, hi],
            "ratio": mean / d, "consistent": lo <= mean <= hi, "verdict": word, "by_percent": pct, "text": text,
            "per_quantity_ratio": dict(zip(names, map(float, per))),
            "filter_std": dict(zip(names, map(float, np.sqrt(np.diag(C))))),
            "quantisation_share": float(np.max(quant / np.diag(C))), "covariance": covariance.get("source")}


def consistency_lines(est: Mapping[str, Any]) -> list[str]:
    """The report's consistency lines: NIS per accelerometer channel with its verdict, and the NEES."""
    c, lines = est["consistency"], []
    channels = {k: v for k, v in (c.get("channels") or {}).items() if v.get("updates")}
    if c.get("updates") and not channels:  # a report from before the per-channel NIS
        lines.append(f"  NIS mean {c['nis_mean']:.3f} (95% bounds {c['nis_mean_bounds'][0]:.3f}.."
                     f"{c['nis_mean_bounds'][1]:.3f}, {'consistent' if c['nis_mean_consistent'] else 'NOT consistent'})")
    if channels:
        lines.append(f"  innovations vs the filter's own variance ({c['updates']} updates; NIS = innovation^2 / "
                     f"its variance, 1 on average when the filter's uncertainty is right):")
    for name, v in channels.items():
        lo, hi = v["bounds"]
        if v["measure"] == "mean":
            how = f"NIS mean {v['nis_mean']:.3f} (95% bounds {lo:.3f}..{hi:.3f})"
        else:
            how = (f"NIS mean {v['nis_mean']:.3f}, but not Gaussian (excess kurtosis {v['excess_kurtosis']:.0f}, "
                   f"a Gaussian's 0: rare large innovations), so by the median: median NIS {v['ratio']:.3f} times "
                   f"chi-square's {CHI2_1_MEDIAN:.3f} (95% bounds {lo:.3f}..{hi:.3f})")
        lines.append(f"    {name:8s} {how}: {v['text']}")
    nees = est.get("nees") or {}
    if nees.get("matched"):
        lo, hi = nees["nees_mean_bounds"]
        per = sorted(nees["per_quantity_ratio"].items(), key=lambda kv: kv[1])
        lines.append(f"  estimate errors vs the plant's truth frames (NEES, {nees['dof']} quantities, {nees['matched']} "
                     f"frames after {nees['settle_s']:g} s): mean {nees['nees_mean']:.2f} (95% bounds {lo:.2f}..{hi:.2f}): "
                     f"{nees['text']}; per quantity from {per[0][0]} {per[0][1]:.2f} to {per[-1][0]} {per[-1][1]:.2f}")
    elif nees.get("reason"):
        lines.append(f"  estimate errors vs the plant's truth frames (NEES): not measured ({nees['reason']})")
    return lines


def flag_history(ecu: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ECU's fault flags and mode over the whole run, as (command time ns, flags, mode) entries
    that each hold until the next: the detection log's changes before the first kept record, then
    every kept record.  A result without a detection log (older) gives its records only."""
    t, flags, modes = ecu["time_ns"], ecu["flags"], ecu["mode"]
    if "changes_cycle" not in ecu:
        return t, flags, modes
    before = ecu["changes_cycle"] < int(ecu["first_cycle"])
    return (np.concatenate([ecu["changes_time_ns"][before], t]),
            np.concatenate([ecu["changes_flags"][before], flags]),
            np.concatenate([ecu["changes_mode"][before], modes]))


def realtime_section(plant: Any, ecu: Any, dt: float) -> dict[str, Any] | None:
    """What the ECU's loop did while the plant ran (``None`` for a run without plant steps or
    ECU records): its cycles from the plant's first step to one step after its last, the share of
    them with a fresh sensor set (a recorded counter), and the fallbacks (entries into
    PASSIVE_FALLBACK) then and after the plant's end, when the ECU, still running until it is
    stopped, times out on the sensors it no longer gets. Over the kept records (the window the
    report's ``records`` names) for the cycles, over the whole detection log for the fallbacks."""
    sent = plant["send_time_ns"]
    t, counter = ecu["time_ns"], ecu["counter"]
    if not sent.size or not t.size:
        return None
    first, end = int(sent[0]), int(sent[-1]) + int(round(dt * 1e9))
    during = (t >= first) & (t <= end)
    ht, _, modes = flag_history(ecu)
    entered = np.flatnonzero((modes[1:] == EcuMode.PASSIVE_FALLBACK) & (modes[:-1] != EcuMode.PASSIVE_FALLBACK)) + 1
    when = ht[entered]
    cycles = int(during.sum())
    fresh = int((counter[during] >= 0).sum())
    return {"cycles_while_plant_ran": cycles, "fresh_cycles": fresh,
            "fresh_fraction": fresh / cycles if cycles else None,
            "fallbacks_while_plant_ran": int((when <= end).sum()), "fallbacks_after_plant_end": int((when > end).sum()),
            "lateness": lateness_while(ecu, during)}


def lateness_while(ecu: Any, during: np.ndarray) -> dict[str, Any] | None:
    """The ECU loop's wake-up lateness over the cycles ``during`` selects (a mask over its records):
    ``count``, ``p50_us``, ``p99_us``, ``p99_9_us``, ``max_us``. The ECU's start before the plant's and
    its sensor time-out after the plant's end are not the control loop at work, and dominate a whole
    run's tail (a 10 s run on this host: p99 139 us over the run, 34 us without its first 300 and last 500 cycles). ``None``
    without per-cycle samples (lock-step, or a run longer than the records kept)."""
    files = getattr(ecu, "files", ecu)
    if "lateness_ns" not in files:
        return None
    lat = np.asarray(ecu["lateness_ns"], dtype=np.int64)
    if lat.size == during.size + 1:  # stopped between its wake-up and the cycle's record
        lat = lat[:-1]
    if lat.size != during.size or not during.any():
        return None
    x = lat[during]
    p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9]) / 1e3
    return {"count": int(x.size), "p50_us": float(p50), "p99_us": float(p99), "p99_9_us": float(p999),
            "max_us": float(x.max()) / 1e3}


def fault_section(prep: dict[str, Any], plant: Any, ecu: Any, dt: float) -> list[dict[str, Any]]:
    """Each injected fault: injected, detected (cycles), fallback, recovered (``plant.faults.fault_outcomes``).

    Each ECU cycle is matched to the plant step it answered: the latest step sent before the command.
    Over the whole run however long (:func:`flag_history`), also before the kept records.
    """
    if not prep.get("faults"):
        return []
    t, flags, modes = flag_history(ecu)
    return fault_outcomes(prep["faults"], answered_steps(plant["send_time_ns"], t), flags, modes, dt)


def build_report(plant_config: PlantConfig, ecu_config: EcuConfig, out: Path, bus: BusConfig,
                 in_process: bool) -> dict[str, Any]:
    """The report of a finished run from its nodes' results in ``out``, beside the offline twin."""
    pc = plant_config
    plant = np.load(out / "plant.npz")
    ecu = np.load(out / "ecu.npz")
    prep, erep = json.loads(str(plant["report"])), json.loads(str(ecu["report"]))
    dt = prep["dt"]
    can_m = prep["metrics"]  # empty when no step ran: nothing to compare
    # the twin's metrics over the same steps as the plant's: its steps from the same settle time
    settle = float(prep.get("metrics_settle_s", 0.0))
    off = None
    if prep["steps"]:
        law = make_law(ecu_config.law, **ecu_config.gains)
        road = make_road(pc.road, speed=pc.speed, seed=pc.seed)
        off = run_offline(pc.vehicle(), law, road, prep["steps"] * dt, dt, Actuator(pc.force_limit, pc.actuator_tau),
                          settle=settle)
    compare = {}
    for key, value in can_m.items():
        ref = off.metrics.get(key) if off is not None and off.metrics else None
        compare[key] = {"can": value, "offline": ref,
                        "relative_difference": (value / ref - 1) if ref else None}
    timing = {**prep["timing"], **erep["timing"]}
    matched = matched_cycles(plant, ecu, dt, pc.settle_s())  # once, for the error and the NEES
    return {
        "scenario": {"mode": pc.mode, "law": erep["law"], "vehicle": pc.variant, "road": prep["road"],
                     "road_spec": pc.road, "seed": pc.seed, "duration_s": prep["steps"] * dt, "dt": dt,
                     "bias_mg": pc.bias_mg, "vehicle_params": dict(pc.params)},
        "transport": {"interface": bus.interface, "channel": bus.channel, "in_process": in_process,
                      "timings_representative": not in_process},
        "offline_stable": off.stable if off is not None else None,
        "metrics": compare,
        "metrics_settle_s": settle, "settle_s": pc.settle_s(),
        "estimator": {"error": estimator_error(plant, ecu, dt, pc.settle_s(), matched),
                      "consistency": erep["estimator_consistency"],
                      "nees": estimator_nees(plant, ecu, erep.get("estimator_covariance"), dt, Contract.load(pc.dbc),
                                             pc.settle_s(), matched=matched),
                      "bias_estimate_mps2": dict(zip(("body_front", "body_rear", "wheel_front", "wheel_rear"),
                                                     erep["estimated_bias_mps2"]))},
        "timing": timing,
        "rt": {"plant": prep.get("rt"), "ecu": erep.get("rt")},
        "plant": {k: prep[k] for k in ("steps", "commands", "command_timeouts", "superseded", "rejected", "saturated",
                                         "force_range", "loop")},
        "ecu": {**{k: erep[k] for k in ("cycles", "updates", "mode", "fallbacks", "accepted", "rejected",
                                        "overruns", "saturated", "loop", "detected", "fallback_reasons")},
                "records": erep.get("records"), "late_sets": erep.get("late_sets"),
                "skipped_periods": erep.get("skipped_periods", 0),
                "while_plant_ran": realtime_section(plant, ecu, dt) if pc.mode == "realtime" else None},
        "faults": fault_section(prep, plant, ecu, dt),
        "log": str(out / "run.log"),
    }


#: the unit of each metric, by the start of its name
_UNITS = (("pitch_accel", "rad/s2"), ("body_accel", "m/s2"), ("tire_deflection", "m"), ("susp_travel", "m"),
          ("dynamic_tire_load_ratio", "1"))


def metric_unit(name: str) -> str:
    """The unit of metric ``name`` (``'m/s2'`` for ``body_accel_rms_front``), ``''`` when unknown."""
    return next((unit for prefix, unit in _UNITS if name.startswith(prefix)), "")


def law_text(law: Mapping[str, Any]) -> str:
    """A law's description as people read it: ``skyhook (c_sky 2500, semi_active False)``."""
    name = law.get("law", "?")
    params = []
    for k, v in law.items():
        if k == "law" or v is None:
            continue
        if k == "sha256":
            v = str(v)[:12]
        params.append(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}")
    return f"{name} ({', '.join(params)})" if params else str(name)


def stopped_text(stopped: Mapping[str, Any]) -> str:
    """``stopped by SIGTERM after 12.3 s of 30 s`` (simulated seconds)."""
    return f"stopped by {stopped['reason']} after {stopped['after_s']:.1f} s of {stopped['of_s']:g} s"


def metrics_header(rep: Mapping[str, Any]) -> list[str]:
    """The metric table's header: the time it is over (both columns alike), and a note when the
    run was not longer than its settle time (then the metrics include the start-up)."""
    settle = rep.get("metrics_settle_s", 0.0)
    over = f"metrics over t >= {settle:g} s"
    lines = [f"  {over:34s} {'unit':7s} {'over CAN':>12s} {'offline ideal':>14s} {'diff':>8s}"]
    asked = rep.get("settle_s", 0.0)
    if asked and not settle:
        lines.append(f"  (the run is not longer than the {asked:g} s settle time: the metrics include the "
                     f"estimator's start-up; --settle sets it)")
    return lines


def format_report(rep: dict[str, Any]) -> str:
    s, t = rep["scenario"], rep["transport"]
    lines = [f"hil run: {s['vehicle']} half car, law {law_text(s['law'])}, {s['road']}, {s['duration_s']:g} s, "
             f"mode {s['mode']}",
             f"  bus {t['interface']}:{t['channel']}" + (" (in-process: results real, timings NOT representative)"
                                                         if t["in_process"] else " (separate processes)")]
    if rep.get("stopped"):
        lines.insert(1, f"  STOPPED EARLY: {stopped_text(rep['stopped'])}; the report covers what ran")
    if not rep["metrics"]:
        lines.append("  metrics: none (no steps run)")
    else:
        lines.extend(metrics_header(rep))
    for key, v in rep["metrics"].items():
        diff = f"{100 * v['relative_difference']:+.2f}%" if v["relative_difference"] is not None else "-"
        ref = f"{v['offline']:14.6g}" if v["offline"] is not None else f"{'unstable':>14s}"
        lines.append(f"  {key:34s} {metric_unit(key):7s} {v['can']:12.6g} {ref} {diff:>8s}")
    err = rep["estimator"]["error"]
    if err["matched"]:
        lines.append(f"  estimator error (after {err['settle_s']:g} s, {err['matched']} cycles):")
    else:  # the filter's start-up is left out, and nothing came after it
        lines.append(f"  estimator error: not measured (the run is not longer than the estimator's "
                     f"{err['settle_s']:g} s settle time)")
    for n in ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear"):
        if n in err and err[n]["relative"] is not None:
            lines.append(f"    {n:18s} rms error {err[n]['error_rms']:.5f} m/s = {100 * err[n]['relative']:.1f}% of true rms")
    bias = ", ".join(f"{k} {1000 * v / 9.80665:+.2f} mg" for k, v in rep["estimator"]["bias_estimate_mps2"].items())
    lines.append(f"  estimated accelerometer bias: {bias}")
    lines.extend(consistency_lines(rep["estimator"]))
    lines.append("  timing:")
    lines.extend("    " + line for line in format_rt(rep.get("rt") or {}))
    for summary in rep["timing"].values():
        lines.append("    " + format_summary(summary))
    e, p = rep["ecu"], rep["plant"]
    skipped = f" (and {e['skipped_periods']} periods its loop slept through)" if e.get("skipped_periods") else ""
    lines.append(f"  ECU: {e['cycles']} cycles{skipped}, {e['updates']} updates, {e['fallbacks']} fallbacks, mode {e['mode']}, "
                 f"rejected {e['rejected'] or 0}")
    run = e.get("while_plant_ran")
    if run and run["cycles_while_plant_ran"]:
        lines.append(f"  ECU while the plant ran: {run['fresh_cycles']} of {run['cycles_while_plant_ran']} cycles with a "
                     f"fresh sensor set ({100 * run['fresh_fraction']:.2f} %), {run['fallbacks_while_plant_ran']} "
                     f"fallbacks; {run['fallbacks_after_plant_end']} after its end (sensor time-out once it stopped)")
        if run.get("lateness"):
            lat = run["lateness"]
            lines.append(f"  ECU wake-up lateness while the plant ran: p50 {lat['p50_us']:.1f}, p99 {lat['p99_us']:.1f}, "
                         f"p99.9 {lat['p99_9_us']:.1f}, max {lat['max_us']:.1f} us over {lat['count']} cycles")
    if e.get("late_sets"):
        lines.append("  " + describe_late_sets(e["late_sets"]))
    if rep.get("diag"):
        lines.append("  " + diag_line(rep["diag"]))
    kept = e.get("records") or {}
    if kept.get("dropped"):
        lines.append(f"  ECU records: the last {kept['kept']} cycles kept ({kept['first_cycle']}..{kept['last_cycle']}), "
                     f"{kept['dropped']} earlier ones dropped (capacity {kept['capacity']}): the estimator error is "
                     f"over the kept ones, the faults over the whole run ({kept['changes']} flag/mode changes logged)")
    lines.append(f"  plant: {p['steps']} steps, {p['commands']} commands, {p['command_timeouts']} command timeouts, "
                 f"saturated {p['saturated'] or 0}")
    if "bus_load" in rep:
        lines.append(f"  {format_bus_load(rep['bus_load'])}")
    sec = rep.get("secoc")
    if sec and sec.get("secured"):
        refused = {f"{n} {k}": v for n, r in sec["refused"].items() for k, v in r.items()}
        lines.append(f"  SecOC: {len(sec['messages'])} messages authenticated (AES-128-CMAC truncated to "
                     f"{sec['mac_bits']} bits, {sec['freshness_bits']}-bit freshness on the wire), key file "
                     f"{sec['key_file']}; refused {refused or 0}")
    elif sec:
        lines.append(f"  SecOC: off (plain contract {sec['contract']}: anyone on the bus can send a valid frame)")
    if rep.get("faults"):
        lines.append(f"  faults injected (ECU detections {e.get('detected') or {}}):")
        for f in rep["faults"]:
            det = (f"detected {f['detected_s']:.3f} s after {f['cycles_to_detection']} cycles ({'|'.join(f['flags'])})"
                   if f["detected_s"] is not None else "not detected")
            fb = f"fallback at {f['fallback_s']:.3f} s" if f["fallback"] else "no fallback"
            rec = f", recovered {f['recovered_s']:.3f} s" if f["recovered_s"] is not None else ""
            lines.append(f"    {f['spec']:34s} at {f['injected_s']:.3f} s: {det}; {fb}{rec}")
    r = rep.get("recorder")
    if r:
        local = t["interface"] == "hil-local"  # its own count of the gaps; senders' buffers, not its own, hold frames
        lost = [f"{r[k]} {what}" for k, what in (
            ("dropped_socket", "in its hil-local connections (sequence gaps)" if local else "in its socket queue"),
            ("dropped_interface", "by the interface")) if r.get(k)]
        counted = r.get("dropped_socket") is not None
        lines.append(f"  log: {rep['log']} ({r['frames']} frames; "
                     + (f"LOST {', '.join(lost)}" if lost else
                        ("0 lost (hil-local sequence numbers)" if local and counted else
                         "0 dropped by the kernel" if counted else "in-process bus, nothing can drop"))
                     + ("" if local else buffer_note(r.get("receive_buffer_bytes"), r.get("receive_buffer_asked_bytes") or 0))
                     + ")")
        if r.get("stamps"):
            lines.append("  run.log stamps: " + ("simulated time (lock-step)" if r["stamps"] == "simulated"
                                                 else "wall clock (time of reception)"))
    else:
        lines.append(f"  log: {rep['log']}")
    if rep.get("png"):
        lines.append(f"  response plot: {rep['png']}")
    elif rep.get("png_error"):
        lines.append(f"  response plot: not written ({rep['png_error']})")
    if rep.get("node_output"):
        lines.append(f"  the nodes printed something: {', '.join(rep['node_output'])}")
    return "\n".join(lines)


class RunReport:
    """The report of one run: the ``hil run --json`` dictionary with named views.

    Every vehicle metric measured over CAN is an attribute
    (``report.tire_deflection_rms_front``) and an entry of :attr:`metrics`.
    """

    def __init__(self, data: Mapping[str, Any], out_dir: str | Path) -> None:
        self._data = copy.deepcopy(dict(data))
        self.out_dir = Path(out_dir)

    @classmethod
    def from_out(cls, out_dir: str | Path) -> RunReport:
        """The report a run wrote to ``out_dir/report.json`` (a run made elsewhere, e.g. in ``hil vm``)."""
        path = Path(out_dir) / "report.json"
        try:
            return cls(json.loads(path.read_text()), out_dir)
        except FileNotFoundError:
            raise ReportError(f"no report at {path}: the run did not finish") from None
        except ValueError as exc:
            raise ReportError(f"{path}: not a run report ({one_line(exc)})") from None

    def to_json(self) -> str:
        """The report as ``hil run --json`` prints it."""
        return json.dumps(self._data, indent=2)

    def format(self) -> str:
        """The report as ``hil run`` prints it."""
        return format_report(self._data)

    @property
    def metrics(self) -> dict[str, float]:
        """Vehicle metrics over CAN, by name (``body_accel_rms``, ``tire_deflection_rms_front``, ...)."""
        return {k: v["can"] for k, v in self._data["metrics"].items()}

    @property
    def offline_metrics(self) -> dict[str, float | None]:
        """The same metrics from the offline ideal-state twin (``None`` where it is unstable)."""
        return {k: v["offline"] for k, v in self._data["metrics"].items()}

    @property
    def metrics_settle_s(self) -> float:
        """The start of the run left out of :attr:`metrics` and :attr:`offline_metrics` alike:
        they are over ``t >= metrics_settle_s`` (0 in a run not longer than its settle time)."""
        return float(self._data.get("metrics_settle_s", 0.0))

    @property
    def estimator_error(self) -> dict[str, Any]:
        """RMS estimate error per state after the settling time (see :func:`estimator_error`)."""
        return self._data["estimator"]["error"]

    @property
    def estimator(self) -> dict[str, Any]:
        """Estimator error, NIS consistency and estimated accelerometer biases."""
        return self._data["estimator"]

    @property
    def timing(self) -> dict[str, Any]:
        """Timing summaries by recorder name (not representative when :attr:`in_process`)."""
        return self._data["timing"]

    @property
    def faults(self) -> Any:
        """The faults section (injected faults and their detection), empty when the run had none."""
        return self._data.get("faults") or []

    @property
    def scenario(self) -> dict[str, Any]:
        return self._data["scenario"]

    @property
    def in_process(self) -> bool:
        return bool(self._data["transport"]["in_process"])

    @property
    def stopped(self) -> dict[str, Any] | None:
        """How the run was stopped early (``reason`` such as ``'SIGTERM'``, ``after_s`` and ``of_s``
        simulated seconds), ``None`` when it ran to the end."""
        return copy.deepcopy(self._data.get("stopped"))

    @property
    def png(self) -> Path | None:
        """The response plot the run wrote (None: ``png=False``, or see the report's ``png_error``)."""
        return Path(self._data["png"]) if self._data.get("png") else None

    @property
    def log_path(self) -> Path:
        """The run's CAN log (candump format)."""
        return Path(self._data["log"])

    def to_dict(self) -> dict[str, Any]:
        """The report as ``hil run --json`` prints it (a copy)."""
        return copy.deepcopy(self._data)

    def __getattr__(self, name: str) -> float:
        if name.startswith("_"):
            raise AttributeError(name)
        metrics = self._data["metrics"]
        if name in metrics:
            return metrics[name]["can"]
        raise AttributeError(f"RunReport has no attribute or metric {name!r}; metrics: {sorted(metrics)}")

    def __repr__(self) -> str:
        s = self._data["scenario"]
        return f"RunReport({s.get('vehicle')}, law {s.get('law', {}).get('law')}, {s.get('duration_s')} s, {self.out_dir})"
