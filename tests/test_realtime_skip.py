"""Periods the real-time loop skipped (missed deadlines): ``EcuCore.skip`` advances the ECU's step
count and its estimator's prediction through them, so a stamped set that comes after them is timely
at its own step, as the plant's clock says. Without it the ECU's step count falls behind the plant's
stamps and its filter behind the vehicle: the next sets look "timelier" than any before, are used
at the wrong step, and the innovations explode (a real-time run on a loaded host showed NIS of 365
and 42 IMPLAUSIBLE fallbacks in 2 s)."""

from __future__ import annotations

import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, Contract, FaultFlag, SensorFrame
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law

pytestmark = pytest.mark.timeout(60)

N = 700
MISSED = range(400, 408)  # the loop slept through these 8 ms; their sets are superseded


def _frames(codec: Codec) -> list[list]:
    """The plant's stamped sensor sets per step on ISO C (a smooth road: its innovations stay Gaussian; passive: no force acts, so none is predicted wrong)."""
    from hil_suspension.plant.core import PlantCore
    from hil_suspension.plant.params import HALF_CARS
    from hil_suspension.plant.road import make_road
    from hil_suspension.sim.offline import road_delays

    p, road = HALF_CARS["iwm"], make_road("iso:C")
    plant = PlantCore(p, road.profiles(1e-3, N, road_delays(p, road.speed)), 1e-3)
    out = []
    for k in range(N):
        a = plant.sense()[:4]
        plant.advance(np.zeros(2))
        out.append([codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(a[0]), float(a[2]), k)),
                    codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(a[1]), float(a[3]), k))])
    return out


def _core(codec: Codec) -> EcuCore:
    return EcuCore(Codec(codec.contract), make_law("passive"), Estimator(dt=1e-3), timeout_cycles=3,
                   recover_cycles=3, nis_limit=40.0, nis_cycles=3)


def _run(skip: bool) -> tuple[EcuCore, list[float], list[int]]:
    codec = Codec(Contract.load())
    frames = _frames(codec)
    core = _core(codec)
    nis, flags = [], []
    for k in range(N):
        if k in MISSED:
            continue
        if k == MISSED[-1] + 1:
            for j in MISSED:  # what queued while the loop slept: the ECU takes the latest set
                for msg in frames[j]:
                    core.on_frame(msg)
            if skip:
                core.skip(len(MISSED))
        for msg in frames[k]:
            core.on_frame(msg)
        res = core.cycle()
        nis.append(core.estimator.nis[-1] if res.updated else float("nan"))
        flags.append(int(core.faults))
    return core, nis, flags


def _before_after(nis: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The NIS of the 300 cycles before the gap and of the 50 after it."""
    return np.array(nis[100:MISSED[0]]), np.array(nis[MISSED[0]:MISSED[0] + 50])


def test_skipped_periods_keep_the_step_count_and_the_filter_on_the_plants_clock():
    core, nis, flags = _run(skip=True)
    assert core.cycles == N  # steps, skipped ones included: the stamps stay timely
    rep = core.report()  # the cycles run and the periods skipped, apart
    assert (rep["cycles"], rep["skipped_periods"]) == (N - len(MISSED), len(MISSED))
    before, after = _before_after(nis)
    assert np.nanmax(after) < 40.0  # no burst: the filter predicted through the gap
    assert np.nanmean(after) < 1.5 * np.nanmean(before)
    assert not any(f & int(FaultFlag.IMPLAUSIBLE | FaultFlag.SENSOR_TIMEOUT) for f in flags)
    assert core.late["from_future"] == 0 and core.late["too_late"] == 0


def test_without_skipping_the_sets_after_a_gap_are_used_at_the_wrong_step():
    core, nis, flags = _run(skip=False)
    assert core.cycles == N - len(MISSED)
    before, after = _before_after(nis)
    assert np.nanmax(after) > 100.0 and np.nanmean(after) > 5 * np.nanmean(before)
    assert core.detected["implausible"] >= 1  # what the real-time loop showed before EcuCore.skip


def test_skip_predicts_as_cycles_without_sets_would_with_the_force_held():
    codec = Codec(Contract.load())
    frames = _frames(codec)
    skipping, dropping = _core(codec), _core(codec)
    for k in range(300):
        for core in (skipping, dropping):
            for msg in frames[k]:
                core.on_frame(msg)
            core.cycle()
    skipping.skip(2)
    dropping.estimator.predict(np.zeros(2))  # the passive law's force, held
    dropping.estimator.predict(np.zeros(2))
    np.testing.assert_allclose(skipping.estimator.x, dropping.estimator.x, rtol=1e-12, atol=1e-15)
    assert skipping.cycles == 302 and skipping.faults == FaultFlag.NONE
    with pytest.raises(ValueError):
        skipping.skip(-1)
