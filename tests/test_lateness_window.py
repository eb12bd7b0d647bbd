"""The ECU's wake-up lateness while the plant ran (the report's ``while_plant_ran`` section, what
``hil bench diag-load`` compares): the samples of the cycles inside the plant's run, not those of the
ECU's start before it or of its sensor time-out after it, from hand-made records."""

from __future__ import annotations

import numpy as np
import pytest

from hil_suspension.bench.report import lateness_while, realtime_section
from hil_suspension.dbc import EcuMode

MS = 1_000_000
ACTIVE = int(EcuMode.ACTIVE)


def records(n: int, start_ms: float, lateness_ns: np.ndarray | None) -> dict[str, np.ndarray]:
    t = (np.arange(n) * MS + int(start_ms * MS)).astype(np.int64)
    rec = {"time_ns": t, "counter": np.zeros(n, np.int8), "flags": np.zeros(n, np.uint16),
           "mode": np.full(n, ACTIVE, np.uint8), "first_cycle": np.int64(0),
           "changes_cycle": np.zeros(1, np.int64), "changes_time_ns": t[:1], "changes_flags": np.zeros(1, np.uint16),
           "changes_mode": np.full(1, ACTIVE, np.uint8)}
    if lateness_ns is not None:
        rec["lateness_ns"] = lateness_ns
    return rec


def test_only_the_cycles_while_the_plant_ran_count():
    rng = np.random.default_rng(3)
    # ECU cycles from -49.5 ms (50 before the plant's first step) to 249.5 ms; the plant steps 0..199 ms
    n, before = 300, 50
    lat = rng.integers(10_000, 40_000, n).astype(np.int64)
    lat[:before] = 5_000_000  # a slow start ...
    lat[before + 200:] = 3_000_000  # ... and the sensor time-out after the plant's end (199 ms + one step)
    plant = {"send_time_ns": np.arange(200, dtype=np.int64) * MS}
    run = realtime_section(plant, records(n, -49.5, lat), 1e-3)
    inside = lat[before:before + 200]  # 0.5 .. 199.5 ms: up to one step after the last one sent
    assert run["lateness"]["count"] == inside.size == run["cycles_while_plant_ran"]
    assert run["lateness"]["p99_us"] == pytest.approx(np.percentile(inside, 99) / 1e3)
    assert run["lateness"]["p50_us"] == pytest.approx(np.median(inside) / 1e3)
    assert run["lateness"]["max_us"] == inside.max() / 1e3 < 40.0  # neither the start nor the end is in it


def test_one_sample_more_than_records_is_the_wake_up_of_an_unrecorded_last_cycle():
    lat = np.arange(11, dtype=np.int64) * 1000
    got = lateness_while(records(10, 0.5, lat), np.ones(10, bool))
    assert got["count"] == 10 and got["max_us"] == 9.0  # the eleventh (10 us) left out


@pytest.mark.parametrize("lat", [None, np.zeros(0, np.int64), np.zeros(7, np.int64)])
def test_without_matching_samples_there_is_no_window_figure(lat):
    # lock-step (no samples kept), or samples that cannot be matched to the records
    assert lateness_while(records(10, 0.5, lat), np.ones(10, bool)) is None
