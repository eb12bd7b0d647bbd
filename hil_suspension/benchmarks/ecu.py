"""The ECU compute benchmark, ``hil bench ecu`` (timings measured, never asserted in unit tests).

:func:`bench_ecu`
    Per-cycle ECU compute: decode two sensor frames + Kalman + law + encode the command, then the
    same cycles with SecOC. Returns ``(report, lines)``: a JSON-ready dict and the text printed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from hil_suspension.dbc import Axle, Codec, SensorFrame
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road
from hil_suspension.sim.offline import road_delays

from hil_suspension.benchmarks.common import Limit, check_limits, percentiles_us, verdict

#: ranges of :func:`bench_ecu`'s arguments: the first 200 cycles are warm-up; 200 000 cycles of
#: prepared frames (plain and signed, some 2 kB a cycle) are about 0.4 GB
ECU_LIMITS = {"cycles": Limit(1000, 200_000, "cycles")}

TARGET_ECU_P99_US = 100.0


def _ecu_times(codec: Codec, law: str, frames: list, guard: Any = None, signer: Any = None) -> tuple[np.ndarray, Any]:
    """Per-cycle ECU compute over ``frames`` (pairs of sensor frames), with the SecOC layer
    (``guard`` verifies first, ``signer`` signs the command) when given."""
    import gc

    from hil_suspension.ecu.core import EcuCore
    from hil_suspension.ecu.estimator import Estimator

    ecu = EcuCore(codec, make_law(law), Estimator(dt=codec.contract.cycle_time_s("SENS_FRONT")))
    times = np.zeros(len(frames), dtype=np.int64)
    clock = time.perf_counter_ns
    verify = guard.verify if guard is not None else None
    sign = signer if signer is not None else (lambda m: m)
    gc.collect()
    gc.freeze()
    try:
        for k, (front, rear) in enumerate(frames):
            t0 = clock()
            if verify is None or verify(front) is None:
                ecu.on_frame(front)
            if verify is None or verify(rear) is None:
                ecu.on_frame(rear)
            sign(codec.encode(ecu.cycle().command))
            times[k] = clock() - t0
    finally:
        gc.unfreeze()
    return times, ecu


def bench_ecu(cycles: int = 20000, law: str = "skyhook",
              names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """Per-cycle ECU compute over ``cycles`` cycles of ``law``: decode two sensor frames + Kalman +
    law + encode the command; then the same cycles with SecOC (verify both sensor frames first,
    sign the command) in the same run.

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
    frames = []
    for k in range(n):
        a = core.sense()
        frames.append((codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(a[0]), float(a[2]))),
                       codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(a[1]), float(a[3])))))
        core.advance(np.zeros(2))
    times, ecu = _ecu_times(codec, law, frames)
    with tempfile.TemporaryDirectory(prefix="hil-bench-ecu-") as tmp:
        key = generate_key_file(Path(tmp) / "secoc.key")
        plant = SecOcGuard(codec.contract, "PLANT", key)
        signed = [(plant.sign(f), plant.sign(r)) for f, r in frames]
        guard = SecOcGuard(codec.contract, "ECU", key)
        times_secoc, _ = _ecu_times(codec, law, signed, guard, guard.sign)
    steady_at = ecu.estimator.steady_at  # update index where the gain became the DARE gain

    def stats(us: np.ndarray) -> dict[str, float]:
        return {"cycles": int(us.size), **percentiles_us(us)} if us.size else {"cycles": 0}

    us = times / 1e3
    warm = min(200, n)
    overall = stats(us[warm:])
    steady = stats(us[steady_at:]) if steady_at is not None else {"cycles": 0}
    converging = stats(us[warm:steady_at] if steady_at is not None else us[warm:])
    us_sec = times_secoc / 1e3
    steady_sec = stats(us_sec[steady_at:]) if steady_at is not None else stats(us_sec[warm:])
    judged = steady if steady.get("cycles") else overall
    ok = judged["p99_us"] <= TARGET_ECU_P99_US
    rep = {"law": law, "updates": ecu.updates, "steady_state_from_cycle": steady_at,
           "overall": overall, "converging_gain": converging, "steady_gain": steady,
           "secoc": {"overall": stats(us_sec[warm:]), "steady_gain": steady_sec,
                     "rejected": dict(guard.rejected)},
           "target_p99_us": {"target": TARGET_ECU_P99_US, "measured": judged["p99_us"], "pass": ok,
                             "phase": "steady_gain" if judged is steady else "overall"}}

    def line(name: str, st: dict[str, float]) -> str:
        if not st.get("cycles"):
            return f"  {name:28s} (none)"
        return (f"  {name:28s} {st['cycles']:6d} cycles  p50 {st['p50_us']:7.1f} us  p99 {st['p99_us']:7.1f} us  "
                f"p99.9 {st['p99_9_us']:7.1f} us  max {st['max_us']:7.1f} us")

    lines = [f"hil bench ecu: ECU cycle (decode 2 frames + Kalman update/predict + law + encode), law {law}, "
             f"Kalman gain steady from cycle {steady_at}:",
             line("all (after 200 warm-up)", overall), line("converging gain (full KF)", converging),
             line("steady gain (filterpy ss)", steady),
             line("SecOC on, " + ("steady gain" if steady_at is not None else "all"), steady_sec)
             + "  (verify 2 frames + sign the command, same run; includes the freshness store's writes)",
             f"  target p99 <= {TARGET_ECU_P99_US:g} us ({rep['target_p99_us']['phase']}, SecOC off): {verdict(ok)}"]
    return rep, lines
