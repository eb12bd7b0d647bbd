"""The real-time run's section of the report: the ECU's cycles while the plant ran, their fresh
share, and the fallbacks then and after the plant's end, counted from hand-made records."""

from __future__ import annotations

import numpy as np

from hil_suspension.bench.report import realtime_section
from hil_suspension.dbc import EcuMode

MS = 1_000_000
ACTIVE, FALLBACK = int(EcuMode.ACTIVE), int(EcuMode.PASSIVE_FALLBACK)


def records(modes: list[int], counters: list[int], start_ms: float = 0.5) -> dict[str, np.ndarray]:
    n = len(modes)
    t = (np.arange(n) * MS + int(start_ms * MS)).astype(np.int64)
    mode = np.array(modes, dtype=np.uint8)
    change = np.flatnonzero(np.r_[True, mode[1:] != mode[:-1]])
    return {"time_ns": t, "counter": np.array(counters, dtype=np.int8), "flags": np.zeros(n, np.uint16), "mode": mode,
            "first_cycle": np.int64(0), "changes_cycle": change.astype(np.int64), "changes_time_ns": t[change],
            "changes_flags": np.zeros(change.size, np.uint16), "changes_mode": mode[change]}


def test_cycles_fresh_share_and_fallbacks_are_split_at_the_plants_end():
    plant = {"send_time_ns": np.arange(10, dtype=np.int64) * MS}  # steps at 0..9 ms: the run ends at 10 ms
    # ECU cycles at 0.5 .. 13.5 ms: one fallback at 3.5 ms (recovered at 5.5), one at 11.5 ms after the end
    modes = [ACTIVE] * 3 + [FALLBACK] * 2 + [ACTIVE] * 6 + [FALLBACK] * 3
    counters = [0, 1, 2, -1, -1, 5, 6, 7, 8, 9, -1, -1, -1, -1]
    run = realtime_section(plant, records(modes, counters), 1e-3)
    assert run["cycles_while_plant_ran"] == 10  # 0.5 .. 9.5 ms
    assert run["fresh_cycles"] == 8 and run["fresh_fraction"] == 0.8
    assert run["fallbacks_while_plant_ran"] == 1 and run["fallbacks_after_plant_end"] == 1


def test_a_run_without_steps_has_no_section():
    assert realtime_section({"send_time_ns": np.zeros(0, np.int64)}, records([ACTIVE], [0]), 1e-3) is None
