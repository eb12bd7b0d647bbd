"""The compute benchmarks (timings measured, never asserted in unit tests).

:func:`bench_offline`
    A half-car run (IWM, ground-hook ``c_grd = 5000``, paper road, ``dt`` the DBC's sensor
    cycle, 1 ms) with :mod:`hil_suspension.sim.offline` (``close_loop`` + ``simulate`` +
    metrics), against ``scipy.integrate.solve_ivp`` (RK45, ``max_step = dt``, road velocity held
    per step; timed on a slice and scaled linearly when the run is long) and
    ``scipy.signal.lsim`` (ZOH input) on the same continuous closed loop and road; then batches
    of scenarios (gains x variants x roads) through :func:`hil_suspension.sim.batch.simulate_batch`:
    linear loops and nonlinear ones (semi-active, force limit) with the method it chooses,
    against today's stepped batch (``method="stepped"``) in the same run, and how closely they
    agree. Real-time factors, ratios to the reference, PASS/MISS per target and each method's
    metrics so they can be seen to agree.

The ECU's per-cycle benchmark is :mod:`hil_suspension.benchmarks.ecu`.
Each returns ``(report, lines)``: a JSON-ready dict and the text ``hil bench`` prints.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.metrics import rms, vehicle_metrics
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road
from hil_suspension.plant.weighting import wk_rms

from hil_suspension.dbc import Contract
from hil_suspension.sim.batch import metric_outputs, output_matrices, simulate_batch
from hil_suspension.sim.offline import close_loop, road_delays, road_velocity, simulate

from hil_suspension.benchmarks.common import BenchArgumentError, Limit, check_limits, verdict

#: targets of ``hil bench offline``
TARGET_RTF = 4000.0
TARGET_IVP_RATIO = 50.0
TARGET_BATCH_RTF = 200_000.0  # linear loops, aggregate
TARGET_BATCH_NL_RTF = 30_000.0  # semi-active / saturated loops, aggregate
#: seconds of the nonlinear batch checked against simulate() (Python stepping is slow)
NL_CHECK_S = 20.0
AGREE_TOL = 0.01  # relative difference of body accel RMS counted as agreement

CHECK_OUTPUTS = ("body_accel", "tire_deflection_front", "tire_deflection_rear")

#: ranges of :func:`bench_offline`'s arguments
OFFLINE_LIMITS = {
    "duration": Limit(0.0, 3600.0, "s", whole=False, above=True),
    "batch": Limit(1, 4096, "scenarios"),
    "dt": Limit(1e-4, 0.1, "s", whole=False),
    "repeats": Limit(1, 100, "runs"),
    "ivp_slice": Limit(0.0, 3600.0, "s", whole=False, above=True),
}
#: most steps of one offline run: its outputs (some 20 series of 8 bytes a step) are kept in memory
MAX_OFFLINE_STEPS = 4_000_000

def _best_of(fn: Callable[[], Any], repeats: int, budget: float) -> tuple[float, Any]:
    """Best wall time (time.perf_counter) of up to ``repeats`` calls; stops after ``budget`` s."""
    best, out, spent = float("inf"), None, 0.0
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        el = time.perf_counter() - t0
        best, spent = min(best, el), spent + el
        if spent > budget:
            break
    return best, out


def _summary(y: dict[str, np.ndarray], fs: float) -> dict[str, float]:
    return {
        "body_accel_rms": rms(y["body_accel"]),
        "body_accel_wk_rms": wk_rms(y["body_accel"], fs, settle=0.0),
        "tire_deflection_rms_front": rms(y["tire_deflection_front"]),
        "tire_deflection_rms_rear": rms(y["tire_deflection_rear"]),
    }


def _fmt_metrics(m: dict[str, float]) -> str:
    return (f"body acc {m['body_accel_rms']:.5f} m/s², Wk {m['body_accel_wk_rms']:.5f} m/s², "
            f"tyre defl front {m['tire_deflection_rms_front'] * 1e3:.4f} mm, "
            f"rear {m['tire_deflection_rms_rear'] * 1e3:.4f} mm")


def sensor_cycle_s(dbc: str | Path | None = None) -> float:
    """The DBC's sensor cycle time (``SENS_FRONT``), s: the step of the offline benchmark."""
    return Contract.load(dbc).cycle_time_s("SENS_FRONT")


def bench_offline(duration: float = 600.0, batch: int = 256, dt: float | None = None, repeats: int = 3,
                  ivp_slice: float = 20.0, names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """``duration`` simulated seconds at step ``dt`` (default :func:`sensor_cycle_s`), the best of
    ``repeats`` where cheap, solve_ivp timed on at most ``ivp_slice`` s; a batch of ``batch``
    scenarios. Returns the report and its lines.

    Each argument is checked against :data:`OFFLINE_LIMITS` first (a
    :class:`~hil_suspension.benchmarks.common.BenchArgumentError` naming it, as ``names`` calls it)."""
    from scipy.integrate import solve_ivp
    from scipy.signal import lsim

    given = check_limits(OFFLINE_LIMITS, dict(duration=duration, batch=batch, dt=dt, repeats=repeats,
                                              ivp_slice=ivp_slice), names)
    duration, batch, repeats, ivp_slice = given["duration"], given["batch"], given["repeats"], given["ivp_slice"]
    dt = float(sensor_cycle_s() if given["dt"] is None else given["dt"])
    n = int(round(duration / dt))
    if n > MAX_OFFLINE_STEPS or n < 2:
        name = (names or {}).get
        raise BenchArgumentError(f"{name('duration', 'duration')} {duration:g} s at {name('dt', 'dt')} {dt:g} s "
                                 f"is {n} steps; allowed: 2 to {MAX_OFFLINE_STEPS} (each step's outputs are "
                                 f"kept in memory)")
    fs = 1.0 / dt
    params = HALF_CARS["iwm"]
    law = make_law("groundhook", c_grd=5000.0)
    road = make_road("paper", speed=20.0, seed=0)
    zr = road.profiles(dt, n, road_delays(params, road.speed))
    model = build_model(params)
    lines = [f"hil bench offline: half car, IWM, groundhook c_grd = 5000 N s/m, {road.label}, {duration:g} s "
             f"at dt = {dt * 1e3:g} ms; batch of {batch} scenarios"]
    rep: dict[str, Any] = {"duration": duration, "dt": dt, "scenario": "half/iwm/groundhook c_grd=5000/paper"}

    # --- ours: close_loop + simulate + metrics
    def ours_once():
        loop = close_loop(model, law, dt)
        res = simulate(loop, zr)
        return loop, res, vehicle_metrics(res.outputs, res.corners, res.static_loads, dt)

    t_ours, (loop, res, m_ours) = _best_of(ours_once, repeats, budget=10.0)
    rtf = duration / t_ours
    ours = _summary({k: res[k] for k in CHECK_OUTPUTS}, fs)
    rep["offline"] = {"seconds": t_ours, "rtf": rtf, "metrics": ours}
    lines.append(f"sim.offline    {t_ours:8.3f} s   real-time factor {rtf:10.0f}x   "
                 f"(target >= {TARGET_RTF:g}x: {verdict(rtf >= TARGET_RTF)})")
    lines.append(f"  metrics: {_fmt_metrics(ours)}")

    # --- the same loop in continuous time: x' = (A + Bc K) x + (Br + Bc Kr) w, w held per step
    plant = loop.plant
    Ac = plant.A + plant.Bc @ loop.K
    Bc = plant.Br + plant.Bc @ loop.Kr
    Cy, Dy = output_matrices(loop, CHECK_OUTPUTS)
    W = road_velocity(zr, dt)  # (nw, n)
    t = np.arange(n) * dt

    t0 = time.perf_counter()
    _, y_lsim, _ = lsim((Ac, Bc, Cy, Dy), W.T, t, interp=False)
    t_lsim = time.perf_counter() - t0
    y_lsim = np.atleast_2d(y_lsim.T) if y_lsim.ndim > 1 else y_lsim[None]
    lsim_m = _summary(dict(zip(CHECK_OUTPUTS, y_lsim)), fs)
    rep["lsim"] = {"seconds": t_lsim, "rtf": duration / t_lsim, "ratio": t_lsim / t_ours, "metrics": lsim_m}

    # solve_ivp in the coordinates xa = x - Br zr (tyre deflection -> wheel position), so that
    # the right-hand side sees the piecewise-linear road zr(t) (continuous) rather than its
    # velocity, which jumps every step and would be smeared by RK45 steps that straddle a jump:
    #   xa' = Ac xa + (Ac Br) zr(t) + (Bc Kr) w(t),   x = xa + Br zr   (Br: plant road input)
    n_ivp = max(2, min(n, int(round(float(ivp_slice) / dt))))  # at least two samples to integrate between
    Wt, Zt = W[:, :n_ivp], zr[:, :n_ivp + 1]
    Br = plant.Br
    AcBr, BcKr = Ac @ Br, plant.Bc @ loop.Kr
    has_kr = bool(np.any(BcKr))

    def rhs(tt: float, xa: np.ndarray) -> np.ndarray:
        k = min(int(tt * fs + 1e-9), n_ivp - 1)
        z = Zt[:, k] + (tt - k * dt) * Wt[:, k]  # road held at velocity w_k over step k
        dx = Ac @ xa + AcBr @ z
        return dx + BcKr @ Wt[:, k] if has_kr else dx

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, t[n_ivp - 1]), np.zeros(plant.n_states), method="RK45",
                    t_eval=t[:n_ivp], max_step=dt)
    t_ivp_slice = time.perf_counter() - t0
    x_ivp = sol.y + Br @ Zt[:, :n_ivp]
    scaled = n_ivp < n
    t_ivp = t_ivp_slice * n / n_ivp
    y_ivp = Cy @ x_ivp + Dy @ Wt
    ivp_m = _summary(dict(zip(CHECK_OUTPUTS, y_ivp)), fs)
    ours_slice = _summary({k: res[k][:n_ivp] for k in CHECK_OUTPUTS}, fs)
    ratio_ivp = t_ivp / t_ours
    rep["solve_ivp"] = {"seconds": t_ivp, "measured_seconds": t_ivp_slice, "simulated": n_ivp * dt,
                        "scaled": scaled, "ratio": ratio_ivp, "metrics": ivp_m,
                        "offline_metrics_same_slice": ours_slice, "status": sol.message}
    lines.append(f"solve_ivp RK45 {t_ivp:8.3f} s   ours is {ratio_ivp:8.1f}x faster   "
                 f"(target >= {TARGET_IVP_RATIO:g}x: {verdict(ratio_ivp >= TARGET_IVP_RATIO)})"
                 + (f"   [measured {t_ivp_slice:.3f} s over the first {n_ivp * dt:g} s, "
                    f"scaled linearly to {duration:g} s]" if scaled else ""))
    lines.append(f"  metrics{' (first %g s)' % (n_ivp * dt) if scaled else ''}: {_fmt_metrics(ivp_m)}")
    if scaled:
        lines.append(f"  offline, same {n_ivp * dt:g} s: {_fmt_metrics(ours_slice)}")
    lines.append(f"signal.lsim    {t_lsim:8.3f} s   ours is {t_lsim / t_ours:8.1f}x faster")
    lines.append(f"  metrics: {_fmt_metrics(lsim_m)}")
    d_ivp = abs(ivp_m["body_accel_rms"] / ours_slice["body_accel_rms"] - 1)
    d_lsim = abs(lsim_m["body_accel_rms"] / ours["body_accel_rms"] - 1)
    agree = d_ivp <= AGREE_TOL and d_lsim <= AGREE_TOL
    rep["agreement"] = {"body_accel_rms_rel_diff_solve_ivp": d_ivp, "body_accel_rms_rel_diff_lsim": d_lsim,
                        "tolerance": AGREE_TOL, "agree": agree}
    lines.append(f"  body accel RMS vs offline: solve_ivp {d_ivp * 100:.3f} %, lsim {d_lsim * 100:.3f} % "
                 f"(continuous feedback vs 1 kHz sampled; within {AGREE_TOL * 100:g} %: {verdict(agree)})")

    # --- batch: gains x variants x roads, today's stepped batch the reference in the same run
    n_gains = max(1, batch // 4)
    gains = np.linspace(0.0, 8000.0, n_gains)
    t0 = time.perf_counter()
    linear = [close_loop(build_model(HALF_CARS[v]), make_law("groundhook", c_grd=float(g)), dt)
              for v in ("normal", "iwm") for g in gains]
    # nonlinear: semi-active clipping everywhere, a force limit on every other loop
    nonlinear = [close_loop(build_model(HALF_CARS[v]), make_law("groundhook", c_grd=float(g), semi_active=True,
                                                                f_max=1500.0 if k % 2 else None), dt)
                 for v in ("normal", "iwm") for k, g in enumerate(gains)]
    t_build = time.perf_counter() - t0
    outs = metric_outputs(linear[0])
    warm = simulate_batch(nonlinear[:1], zr[:, :11], outs)  # numba's compile (or cache load) is not timed
    b = _batch_runs(linear, nonlinear, outs, n, dt, params)
    agg = {k: b["simulated"][k] * duration / b["seconds"][k] if b["seconds"][k] else 0.0 for k in b["seconds"]}
    ref = agg["reference"]
    rep["batch"] = {"scenarios": len(linear) * 2, "gains": n_gains, "build_seconds": t_build,
                    "seconds": b["seconds"], "simulated": b["simulated"], "aggregate_rtf": agg,
                    "ratio_to_reference": {k: v / ref for k, v in agg.items()} if ref else None,
                    "methods": b["methods"], "notes": b["notes"], "agreement": b["agreement"],
                    "warm_up_method": list(warm["method"])}
    lines.append(f"batch of {len(linear) * 2} scenarios ({n_gains} gains x 2 variants x 2 roads), "
                 f"{duration:g} s each (+{t_build:.3f} s closing the loops):")
    lines.append(f"  reference simulate_batch(method='stepped'), linear: {b['seconds']['reference']:8.3f} s  "
                 f"aggregate {ref:10.0f}x")
    targets = {"linear": TARGET_BATCH_RTF, "nonlinear": TARGET_BATCH_NL_RTF}
    for key, target in targets.items():
        lines.append(f"  {key:9s} auto [{', '.join(sorted(b['methods'][key]))}]: {b['seconds'][key]:8.3f} s  "
                     f"aggregate {agg[key]:10.0f}x  = {agg[key] / ref:6.1f}x the reference   "
                     f"(target >= {target:g}x: {verdict(agg[key] >= target)}); "
                     f"max relative difference {b['agreement'][key]:.2e} against {b['against'][key]}")
    for note in b["notes"]:
        lines.append(f"  note: {note}")
    single_ratio = rtf / (ref / max(1, b["simulated"]["reference"])) if ref else float("nan")
    lines.append(f"  single run {rtf:.0f}x is {single_ratio:.1f}x the reference's per-scenario rate")
    rep["offline"]["ratio_to_reference_per_scenario"] = single_ratio
    rep["targets"] = {
        "offline_rtf": {"target": TARGET_RTF, "measured": rtf, "pass": rtf >= TARGET_RTF},
        "solve_ivp_ratio": {"target": TARGET_IVP_RATIO, "measured": ratio_ivp, "pass": ratio_ivp >= TARGET_IVP_RATIO},
        "batch_linear_rtf": {"target": TARGET_BATCH_RTF, "measured": agg["linear"],
                             "pass": agg["linear"] >= TARGET_BATCH_RTF},
        "batch_nonlinear_rtf": {"target": TARGET_BATCH_NL_RTF, "measured": agg["nonlinear"],
                                "pass": agg["nonlinear"] >= TARGET_BATCH_NL_RTF},
    }
    return rep, lines


def _batch_runs(linear: list, nonlinear: list, outs: list[str], n: int, dt: float, params: Any) -> dict[str, Any]:
    """Time the reference (stepped), linear (auto) and nonlinear (auto) batches on the paper and ISO C
    roads; their agreement: linear against the reference, nonlinear against
    :func:`hil_suspension.sim.offline.simulate` of two loops on the first :data:`NL_CHECK_S` s."""
    keys = ("reference", "linear", "nonlinear")
    seconds, simulated = dict.fromkeys(keys, 0.0), dict.fromkeys(keys, 0)
    methods: dict[str, set[str]] = {k: set() for k in keys}
    notes: list[str] = []
    agree = {"linear": 0.0, "nonlinear": 0.0}
    m = min(n, int(round(NL_CHECK_S / dt)))
    for spec in ("paper", "iso:C"):
        rd = make_road(spec, speed=20.0, seed=0)
        zb = rd.profiles(dt, n, road_delays(params, rd.speed))
        res = {}
        for key, loops, how in (("reference", linear, "stepped"), ("linear", linear, "auto"),
                                ("nonlinear", nonlinear, "auto")):
            t0 = time.perf_counter()
            res[key] = simulate_batch(loops, zb, outs, method=how)
            seconds[key] += time.perf_counter() - t0
            simulated[key] += int(res[key]["stable"].sum())
            methods[key] |= {str(x) for x in res[key]["method"] if x}
            notes += res[key]["notes"]
        ok = res["reference"]["stable"]
        agree["linear"] = max(agree["linear"], max(float(np.max(np.abs(res["linear"][k][ok] / res["reference"][k][ok] - 1)))
                                                   for k in outs + ["body_accel_wk_rms"]))
        picks = [i for i in (0, len(nonlinear) - 1) if nonlinear[i].stability.stable]
        short = simulate_batch([nonlinear[i] for i in picks], zb[:, :m + 1], outs)
        for j, i in enumerate(picks):
            ref = simulate(nonlinear[i], zb[:, :m + 1], outs)
            for k in outs:
                agree["nonlinear"] = max(agree["nonlinear"], abs(short[k][j] / rms(ref[k]) - 1))
            agree["nonlinear"] = max(agree["nonlinear"], abs(short["body_accel_wk_rms"][j]
                                                             / wk_rms(ref["body_accel"], 1.0 / dt, settle=0.0) - 1))
    against = {"linear": "the reference", "nonlinear": f"simulate() of 2 loops a road over {m * dt:g} s"}
    return {"seconds": seconds, "simulated": simulated, "methods": {k: sorted(v) for k, v in methods.items()},
            "notes": sorted(set(notes)), "agreement": agree, "against": against}
