"""Late (out-of-sequence) accelerometer measurements, ``Estimator.update_late`` (``ecu/late.py``): applied
at their own step by roll-back and replay they give the estimate of a twin estimator that had them on
time, in the full recursion and in the periodic steady state; too late ones are refused and counted;
and in a closed loop with the plant the innovations stay as consistent as on time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_suspension.dbc import Contract
from hil_suspension.dbc.values import ConfigError
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.core import PlantCore
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road, wheel_delays

pytestmark = pytest.mark.timeout(60)

DT = 1e-3
PERIOD = 10
SETTLE = 1000  # cycles of start-up left out of the closed loop's NIS means


def _delays(n: int, seed: int, start: int = 0, fraction: float = 0.25) -> np.ndarray:
    """Per cycle, how many cycles late its reading arrives (0: on time), 1-5, none in the last 6 cycles."""
    rng = np.random.default_rng(seed)
    d = np.where(rng.random(n) < fraction, rng.integers(1, 6, n), 0)
    d[:start] = 0
    d[n - 6:] = 0
    return d


def _twins(late: Estimator, twin: Estimator, n: int, delay: np.ndarray, seed: int):
    """Both fed the same readings, heights and forces; ``late`` gets each delayed reading ``delay[j]``
    cycles late (after the arrival cycle's own updates). The largest relative state difference over the
    cycles with nothing pending, the NIS of each late reading applied with no earlier one pending
    (else its step's prediction lacks that one) and of the twin's on-time update, and
    whether ``late`` was steady after each cycle whose late readings left nothing pending."""
    rng = np.random.default_rng(seed)
    arrivals: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    u = np.zeros(2)
    err = np.zeros(late.kf.dim_x)
    scale = np.full(late.kf.dim_x, 1e-300)
    nis_late, nis_twin, steady_after = {}, {}, []
    for k in range(n):
        accel, height = rng.normal(0, 0.3, 4), rng.normal(0, 2e-4, 2)
        nis_twin[k] = twin.update(accel, u)
        if delay[k]:
            arrivals.setdefault(k + int(delay[k]), []).append((k, accel, u.copy()))
        else:
            late.update(accel, u)
        if k % PERIOD == 0:
            twin.update_height(height)
            late.update_height(height)
        came = arrivals.pop(k, [])
        for i, (j, a, up) in enumerate(came):
            nis = late.update_late(a, up, k - j)
            earlier = [e[0] for e in came[i + 1:]] + [e[0] for w in arrivals.values() for e in w]
            if not any(e < j for e in earlier):  # its own step's prediction had every earlier reading
                nis_late[j] = nis
        if came and not arrivals:  # every reading sampled so far applied: the drops are filled
            steady_after.append(late.steady)
        u = rng.normal(0, 300, 2)
        twin.predict(u)
        late.predict(u)
        if not arrivals:
            scale = np.maximum(scale, np.abs(twin.x))
            err = np.maximum(err, np.abs(late.x - twin.x))
    return float(np.max(err / scale)), nis_late, nis_twin, steady_after


def test_late_readings_applied_at_their_step_give_the_on_time_estimate_in_the_full_recursion():
    late, twin = Estimator(dt=DT, steady_tol=None), Estimator(dt=DT, steady_tol=None)
    n = 400
    delay = _delays(n, 1)
    err, nis_late, nis_twin, _ = _twins(late, twin, n, delay, 11)
    print(f"{late.late_applied} readings 1-5 cycles late: max relative state difference {err:.2e}")
    assert late.late_applied == np.count_nonzero(delay) > 50 and len(nis_late) > 50
    assert err < 1e-9
    for j, nis in nis_late.items():  # against its own step's prediction: the twin's on-time NIS
        assert nis == pytest.approx(nis_twin[j], rel=1e-9)
    # each reading's per-channel NIS counts once, the replayed updates do not count again
    c_late, s_late = late.channels.sums()[:2]
    c_twin, s_twin = twin.channels.sums()[:2]
    np.testing.assert_array_equal(c_late, np.full(4, n))
    np.testing.assert_array_equal(c_late, c_twin)
    assert late.updates == twin.updates == n and len(late.nis) == n
    consistency = late.consistency()
    assert consistency["late_measurements"] == {"applied": late.late_applied, "rejected": 0, "max_lag": 8}
    assert "late_measurements" not in twin.consistency()


def test_late_readings_in_the_periodic_steady_state_give_the_on_time_estimate_and_keep_it_steady():
    late = Estimator(dt=DT, steady_tol=1e-9, steady_cycles=30)
    twin = Estimator(dt=DT, steady_tol=1e-9, steady_cycles=30)
    P0 = late._gains(PERIOD).P_prior[0]  # both from the periodic limit: steady after ~40 cycles
    twin._gains(PERIOD)  # the twin's periodic gains at once too (computed in steps at its switch otherwise)
    late.kf.P, twin.kf.P = P0.copy(), P0.copy()
    n = 500
    delay = _delays(n, 2, start=100)
    err, nis_late, nis_twin, steady_after = _twins(late, twin, n, delay, 12)
    print(f"{late.late_applied} readings late in the steady state: max relative state difference {err:.2e}")
    assert late.late_applied > 50 and len(nis_late) > 30 and twin.steady
    assert all(steady_after)  # the late reading fills the drop that had left the steady path
    assert err < 1e-9
    for j, nis in nis_late.items():
        assert nis == pytest.approx(nis_twin[j], rel=1e-9)


def test_a_reading_later_than_max_lag_is_refused_and_counted():
    est = Estimator(dt=DT, max_lag=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        est.update(rng.normal(0, 0.3, 4), np.zeros(2))
        est.predict(np.zeros(2))
    x, P = est.x.copy(), est.kf.P.copy()
    assert math.isnan(est.update_late(np.ones(4), np.zeros(2), 4))
    assert est.late_rejected == 1 and est.late_applied == 0 and est.updates == 10
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.kf.P, P)
    assert math.isfinite(est.update_late(np.ones(4), np.zeros(2), 3)) and est.late_applied == 1
    est.reset()  # no roll-back across a restart
    assert math.isnan(est.update_late(np.ones(4), np.zeros(2), 1)) and est.late_rejected == 2
    with pytest.raises(ConfigError):
        est.update_late(np.ones(4), np.zeros(2), -1)
    assert math.isnan(Estimator(dt=DT, max_lag=0).update_late(np.ones(4), np.zeros(2), 1))


def test_closed_loop_with_delayed_readings_the_channels_nis_stays_as_on_time():
    """PlantCore + the default estimator + sky-hook; a quarter of the readings arrive 1-5 cycles late.
    Applied at their own step, each channel's mean NIS after the start-up stays within 20 % of the
    on-time estimator's (the band ``hil estimate`` allows with CAN effects; the wheel channels are
    heavy-tailed, so a few spikes move their mean); used as if current (what the ECU did without time
    stamps) it is several times off."""
    contract = Contract.load()
    sens = contract.message("SENS_FRONT")
    lsb = np.array([sens.get_signal_by_name("BODY_ACC_F").scale] * 2 + [sens.get_signal_by_name("WHEEL_ACC_F").scale] * 2)
    params = HALF_CARS["iwm"]
    road = make_road("paper", speed=20.0, seed=0)
    n = 2500
    zr = road.profiles(DT, n, wheel_delays(params.wheelbase, road.speed))
    plant = PlantCore(params, zr, DT)
    on_time, late, current = (Estimator(dt=DT) for _ in range(3))
    law = make_law("skyhook", c_sky=2500.0)
    delay = _delays(n, 3)
    arrivals: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    u = np.zeros(2)
    ests = {"on time": on_time, "late, at their step": late, "late, as current": current}
    start = {}
    for k in range(n):
        if k == SETTLE:
            start = {name: e.channels.sums()[:2] for name, e in ests.items()}
        z = np.round(plant.sense() / lsb) * lsb
        on_time.update(z, u)
        if delay[k]:
            arrivals.setdefault(k + int(delay[k]), []).append((k, z, u.copy()))
        else:
            late.update(z, u)
            current.update(z, u)
        for j, a, up in arrivals.pop(k, []):
            late.update_late(a, up, k - j)
            current.update(a, u)
        u = np.asarray(law(on_time.corner_estimate()), dtype=float)
        for est in ests.values():
            est.predict(u)
        plant.advance(u)
    means = {}
    for name, e in ests.items():  # over the window after the start-up
        (c0, s0), (c1, s1) = start[name], e.channels.sums()[:2]
        means[name] = (s1 - s0) / (c1 - c0)
    for name, m in means.items():
        print(f"{name}: per-channel NIS mean {np.round(m, 3)}")
    ratio = means["late, at their step"] / means["on time"]
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    assert np.all(means["late, as current"] / means["on time"] > 3)
