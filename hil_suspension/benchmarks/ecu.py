"""The ECU compute benchmark, ``hil bench ecu`` (timings measured, never asserted in unit tests).

:func:`bench_ecu`
    Per-cycle ECU compute: decode two sensor frames + Kalman + law + encode the command, on today's
    path (the codec compiled from the DBC, Python floats) and on the former one (cantools' codec, numpy
    on the 2-element values: :class:`~hil_suspension.benchmarks.ecu_reference.NumpyEcuCore`)
    alternating cycle by cycle in the same run, their command frames compared byte for byte; then the
    same cycles with SecOC, and a per-part profile of both. Returns ``(report, lines)``: a JSON-ready
    dict and the text printed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from hil_suspension.dbc import Axle, Codec, SensorFrame
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law
from hil_suspension.ecu.steady import float_law
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road
from hil_suspension.sim.offline import road_delays

from hil_suspension.benchmarks.common import Limit, check_limits, percentiles_us, verdict
from hil_suspension.benchmarks.ecu_reference import NumpyEcuCore

#: ranges of :func:`bench_ecu`'s arguments: the first 200 cycles are warm-up; 200 000 cycles of
#: prepared frames (plain and signed, some 2 kB a cycle) are about 0.4 GB
ECU_LIMITS = {"cycles": Limit(1000, 200_000, "cycles")}

#: targets of the steady-gain cycle (SecOC off), microseconds
TARGET_ECU_P99_US = 50.0
TARGET_ECU_P50_US = 20.0
#: cycles per turn of the paths in the second comparison (each path on caches of its own)
BLOCK = 500
#: the parts of a cycle the profile times, in signal-path order
PARTS = ("decode", "e2e", "estimator", "law", "encode")


def _path(compiled: bool, law: str, dt: float) -> tuple[EcuCore, Codec]:
    """An ECU core and its codec: today's (compiled codec, float cycle) or the former (cantools, numpy)."""
    codec = Codec(compiled=compiled)
    core = (EcuCore if compiled else NumpyEcuCore)(codec, make_law(law), Estimator(dt=dt))
    return core, codec


def _ecu_times(paths: list[tuple[EcuCore, Codec]], frames: list, guard: Any = None,
               signer: Any = None, block: int = 1) -> tuple[np.ndarray, int]:
    """Per-cycle compute of each path over ``frames`` (pairs of sensor frames), the paths taking turns
    every ``block`` cycles (1: cycle by cycle, so a busy host slows all alike and each cycle of a path
    follows one of the other; :data:`BLOCK`: each path runs on caches of its own, as an ECU does, the
    load still shared within a fraction of a second), with the SecOC layer (``guard`` verifies first,
    ``signer`` signs the command) when given; and in how many cycles all paths sent the same bytes."""
    import gc

    times = np.zeros((len(paths), len(frames)), dtype=np.int64)
    clock = time.perf_counter_ns
    verify = guard.verify if guard is not None else None
    same = 0
    gc.collect()
    gc.freeze()
    try:
        for start in range(0, len(frames), block):
            turn = range(start, min(start + block, len(frames)))
            sent = []
            for j, (ecu, codec) in enumerate(paths):
                row, data = times[j], []
                for k in turn:
                    front, rear = frames[k]
                    t0 = clock()
                    if verify is None or verify(front) is None:
                        ecu.on_frame(front)
                    if verify is None or verify(rear) is None:
                        ecu.on_frame(rear)
                    msg = codec.encode(ecu.cycle().command)
                    if signer is not None:
                        msg = signer(msg)
                    row[k] = clock() - t0
                    data.append(msg.data)
                sent.append(data)
            same += sum(all(d[i] == sent[0][i] for d in sent) for i in range(len(turn)))
    finally:
        gc.unfreeze()
    return times, same


class _Timed:
    """A call that adds its own duration (ns) to ``totals[part]``: how the profile splits a cycle."""

    def __init__(self, fn: Any, totals: dict[str, int], part: str) -> None:
        self.fn, self.totals, self.part = fn, totals, part

    def __call__(self, *args: Any) -> Any:
        t0 = time.perf_counter_ns()
        try:
            return self.fn(*args)
        finally:
            self.totals[self.part] += time.perf_counter_ns() - t0


class _TimedReceiver:
    """An E2E receiver whose ``check`` is timed."""

    def __init__(self, rx: Any, totals: dict[str, int]) -> None:
        self.check = _Timed(rx.check, totals, "e2e")


def _profile(compiled: bool, law: str, dt: float, frames: list) -> dict[str, float]:
    """Mean microseconds per steady-gain cycle (every cycle where the gain never becomes steady) of each
    part (:data:`PARTS`; ``other`` the rest of the cycle: supervision, bookkeeping, the timers' own
    cost), by timing the parts' calls on one path."""
    # pylint: disable=protected-access
    ecu, codec = _path(compiled, law, dt)
    totals = dict.fromkeys((*PARTS, "cycle"), 0)
    codec.decode = _Timed(codec.decode, totals, "decode")  # type: ignore[method-assign]
    encode = _Timed(codec.encode, totals, "encode")
    ecu._rx = [_TimedReceiver(rx, totals) for rx in ecu._rx]
    ecu._fast_rx = {k: ecu._sensor_ingress(i, _Timed(read, totals, "decode"))  # made again on the timed parts
                    for k, (i, read) in ecu._sensor_readers.items()}
    est = ecu.estimator
    # the full path's calls, and the steady fast path's (ecu.steady)
    for name in ("update", "predict", "corner_estimate", "finite", "steady_update", "steady_predict"):
        setattr(est, name, _Timed(getattr(est, name), totals, "estimator"))
    floats = float_law(ecu.law)
    if floats is not None:  # the fast path calls the law's float form
        ecu._law_seen, ecu._law_floats = ecu.law, _Timed(floats, totals, "law")
    ecu.law = _Timed(ecu.law, totals, "law")
    if floats is not None:
        ecu._law_seen = ecu.law
    clock = time.perf_counter_ns
    before, first = dict(totals), 0  # totals before the steady gain, and its first cycle
    for k, (front, rear) in enumerate(frames):
        if est.steady_at is not None and not first:
            before, first = dict(totals), k
        t0 = clock()
        ecu.on_frame(front)
        ecu.on_frame(rear)
        encode(ecu.cycle().command)
        totals["cycle"] += clock() - t0
    if not first:  # the gain never became steady: every cycle
        before = dict.fromkeys(totals, 0)
    n = len(frames) - first
    mean = {p: (totals[p] - before[p]) / n / 1e3 for p in (*PARTS, "cycle")}
    return {**mean, "other": mean["cycle"] - sum(mean[p] for p in PARTS), "cycles": n,
            "phase": "steady_gain" if first else "overall"}


def _node_defaults(law: str, dt: float, codec: Codec, accel: np.ndarray, defl: np.ndarray) -> dict[str, Any]:
    """Today's path on issue 14's "after" estimator (``EcuConfig(**AFTER_ECU)``, not yet the node's default:
    the ride height every ``SENS_HEIGHT`` cycle, its periodic steady state, event steps), cycle by cycle:
    the cycles after its steady gain, and in how many the estimator let the steady fast path run."""
    import gc

    from hil_suspension.dbc import HeightFrame
    from hil_suspension.ecu.config import AFTER_ECU, EcuConfig

    period = max(1, round(codec.contract.cycle_time_s("SENS_HEIGHT") / dt))
    est = Estimator(dt=dt, **EcuConfig(**AFTER_ECU).estimator_options())
    ecu = EcuCore(Codec(codec.contract), make_law(law), est)
    n, clock, enc = len(accel), time.perf_counter_ns, ecu.codec.encode
    frames = []
    for k, (a, d) in enumerate(zip(accel.tolist(), defl.tolist())):
        frames.append([*([codec.encode(HeightFrame((k // period) & 0xF, d[0], d[1]))] if k % period == 0 else []),
                       codec.encode(SensorFrame(Axle.FRONT, k & 0xF, a[0], a[2])),
                       codec.encode(SensorFrame(Axle.REAR, k & 0xF, a[1], a[3]))])
    times, fast = np.zeros(n, dtype=np.int64), 0
    gc.collect()
    gc.freeze()
    try:
        for k, msgs in enumerate(frames):
            fast += k % period != 0 and est.steady_ready()  # the gate open, no height due: the fast path's
            t0 = clock()
            for msg in msgs:
                ecu.on_frame(msg)
            enc(ecu.cycle().command)
            times[k] = clock() - t0
    finally:
        gc.unfreeze()
    start = max(est.steady_at or n, 200)
    return {"height_every_cycles": period, "steady_state_from_cycle": est.steady_at, "event_steps": est.fades,
            "steady_ready_cycles": int(fast), "steady_gain": _stats(times[start:] / 1e3)}


def _stats(us: np.ndarray) -> dict[str, float]:
    return {"cycles": int(us.size), **percentiles_us(us)} if us.size else {"cycles": 0}


def _phases(us: np.ndarray, steady_at: int | None, warm: int) -> dict[str, dict[str, float]]:
    """The cycles after warm-up, before the steady gain (full Kalman recursion) and with it."""
    return {"overall": _stats(us[warm:]),
            "converging_gain": _stats(us[warm:steady_at] if steady_at is not None else us[warm:]),
            "steady_gain": _stats(us[steady_at:]) if steady_at is not None else {"cycles": 0}}


def bench_ecu(cycles: int = 20000, law: str = "skyhook",
              names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """Per-cycle ECU compute over ``cycles`` cycles of ``law``: decode two sensor frames + Kalman +
    law + encode the command, today's path against the former one (alternating cycle by cycle, same
    run, the command frames compared; then again taking turns every :data:`BLOCK` cycles, in
    ``blocks``); then today's path with SecOC (verify both sensor frames first, sign the command) and
    a per-part profile of both paths, in the same run.

    The frames are made beforehand by the plant core (IWM half car, paper road),
    so only the ECU's work is timed, one cycle at a time with time.perf_counter_ns.
    ``cycles`` is checked against :data:`ECU_LIMITS` first (named as ``names`` says).
    """
    import tempfile

    from hil_suspension.dbc.guard import SecOcGuard
    from hil_suspension.dbc.secoc import generate_key_file
    from hil_suspension.plant.core import PlantCore

    n = check_limits(ECU_LIMITS, {"cycles": cycles}, names)["cycles"]
    make_law(law)  # an unknown law fails before the frames are made
    codec = Codec()
    dt = codec.contract.cycle_time_s("SENS_FRONT")
    p = HALF_CARS["iwm"]
    road = make_road("paper")
    core = PlantCore(p, road.profiles(dt, n, road_delays(p, road.speed)), dt)
    frames, accel, defl = [], np.zeros((n, 4)), np.zeros((n, 2))
    for k in range(n):
        a = core.sense()
        accel[k], defl[k] = a[:4], core.truth()[[4, 5]]  # TRUTH: the suspension deflections front, rear
        frames.append((codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(a[0]), float(a[2]))),
                       codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(a[1]), float(a[3])))))
        core.advance(np.zeros(2))
    paths = [_path(True, law, dt), _path(False, law, dt)]
    times, same = _ecu_times(paths, frames)
    ecu = paths[0][0]
    times_b, same_b = _ecu_times([_path(True, law, dt), _path(False, law, dt)], frames, block=BLOCK)
    with tempfile.TemporaryDirectory(prefix="hil-bench-ecu-") as tmp:
        key = generate_key_file(Path(tmp) / "secoc.key")
        plant = SecOcGuard(codec.contract, "PLANT", key)
        signed = [(plant.sign(f), plant.sign(r)) for f, r in frames]
        guard = SecOcGuard(codec.contract, "ECU", key)
        times_secoc, _ = _ecu_times([_path(True, law, dt)], signed, guard, guard.sign)
    profile = {"today": _profile(True, law, dt, frames), "former": _profile(False, law, dt, frames)}
    node = _node_defaults(law, dt, codec, accel, defl)
    steady_at = ecu.estimator.steady_at  # update index where the gain became the DARE gain
    warm = min(200, n)
    new, old = _phases(times[0] / 1e3, steady_at, warm), _phases(times[1] / 1e3, steady_at, warm)
    us_sec = times_secoc[0] / 1e3
    steady_sec = _stats(us_sec[steady_at:]) if steady_at is not None else _stats(us_sec[warm:])
    phase = "steady_gain" if new["steady_gain"].get("cycles") else "overall"
    judged, former = new[phase], old[phase]
    ok99, ok50 = judged["p99_us"] <= TARGET_ECU_P99_US, judged["p50_us"] <= TARGET_ECU_P50_US
    new_b, old_b = _phases(times_b[0] / 1e3, steady_at, warm), _phases(times_b[1] / 1e3, steady_at, warm)
    judged_b, former_b = new_b[phase], old_b[phase]
    ok99_b, ok50_b = judged_b["p99_us"] <= TARGET_ECU_P99_US, judged_b["p50_us"] <= TARGET_ECU_P50_US
    blocks = {"block_cycles": BLOCK, **new_b, "former_path": old_b,
              "identical_command_frames": {"cycles": n, "identical": same_b},
              "speedup": {"phase": phase, "p50": former_b["p50_us"] / judged_b["p50_us"],
                          "p99": former_b["p99_us"] / judged_b["p99_us"]},
              "target_p99_us": {"target": TARGET_ECU_P99_US, "measured": judged_b["p99_us"], "pass": ok99_b,
                                "phase": phase},
              "target_p50_us": {"target": TARGET_ECU_P50_US, "measured": judged_b["p50_us"], "pass": ok50_b,
                                "phase": phase}}
    rep = {"law": law, "updates": ecu.updates, "steady_state_from_cycle": steady_at, **new,
           "former_path": old, "identical_command_frames": {"cycles": n, "identical": same},
           "speedup": {"phase": phase, "p50": former["p50_us"] / judged["p50_us"],
                       "p99": former["p99_us"] / judged["p99_us"]},
           "profile_us": profile, "blocks": blocks, "node_defaults": node,
           "secoc": {"overall": _stats(us_sec[warm:]), "steady_gain": steady_sec, "rejected": dict(guard.rejected)},
           "target_p99_us": {"target": TARGET_ECU_P99_US, "measured": judged["p99_us"], "pass": ok99, "phase": phase},
           "target_p50_us": {"target": TARGET_ECU_P50_US, "measured": judged["p50_us"], "pass": ok50, "phase": phase}}

    def line(name: str, st: dict[str, float]) -> str:
        if not st.get("cycles"):
            return f"  {name:34s} (none)"
        return (f"  {name:34s} {st['cycles']:6d} cycles  p50 {st['p50_us']:7.1f} us  p99 {st['p99_us']:7.1f} us  "
                f"p99.9 {st['p99_9_us']:7.1f} us  max {st['max_us']:7.1f} us")

    def parts(name: str, pr: dict[str, float]) -> str:
        return (f"  profile {name:8s} (mean us per cycle, {pr['phase'].replace('_', ' ')}) "
                + "  ".join(f"{k} {pr[k]:.1f}" for k in (*PARTS, "other", "cycle")))

    lines = [f"hil bench ecu: ECU cycle (decode 2 frames + Kalman update/predict + law + encode), law {law}, "
             f"Kalman gain steady from cycle {steady_at}; today's path (compiled codec, floats) and the former "
             f"(cantools codec, numpy) alternating:",
             line("today: all (after 200 warm-up)", new["overall"]), line("today: converging gain (full KF)",
                                                                          new["converging_gain"]),
             line("today: steady gain (fused step)", new["steady_gain"]),
             line("former: all (after 200 warm-up)", old["overall"]),
             line("former: steady gain", old["steady_gain"]),
             f"  {phase.replace('_', ' ')}: former / today p50 {rep['speedup']['p50']:.2f}x, "
             f"p99 {rep['speedup']['p99']:.2f}x; identical command frames in {same} of {n} cycles",
             line("today, SecOC on, " + ("steady gain" if steady_at is not None else "all"), steady_sec)
             + "  (verify 2 frames + sign the command; includes the freshness store's writes)",
             parts("today", profile["today"]), parts("former", profile["former"]),
             f"  target p99 <= {TARGET_ECU_P99_US:g} us: {verdict(ok99)}, p50 <= {TARGET_ECU_P50_US:g} us: "
             f"{verdict(ok50)} ({phase.replace('_', ' ')}, SecOC off, today's path, alternating cycle by cycle)",
             f"  the same, the paths taking turns every {BLOCK} cycles (each on caches of its own, as an ECU "
             f"process runs):",
             line("today: steady gain", new_b[phase]), line("former: steady gain", old_b[phase]),
             f"  {phase.replace('_', ' ')}: former / today p50 {blocks['speedup']['p50']:.2f}x, "
             f"p99 {blocks['speedup']['p99']:.2f}x; identical command frames in {same_b} of {n} cycles; "
             f"target p99: {verdict(ok99_b)}, p50: {verdict(ok50_b)}",
             f"  issue 14's after estimator (ride height every {node['height_every_cycles']} cycles, event "
             f"steps: {node['event_steps']}; steady from cycle {node['steady_state_from_cycle']}), today's path; "
             f"the fast path's gate open in {node['steady_ready_cycles']} of {n} cycles:",
             line("after estimator: steady gain", node["steady_gain"])]
    return rep, lines
