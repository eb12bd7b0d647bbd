"""The estimator's model changes while it runs (ecu/model_switch.py, ecu/riccati.py): steady gains
computed in steps (checked against scipy's one-shot solutions), installed at a cycle boundary, copies
that replay a computation to the same step, and the fall-back to the displacement road model when
no ride height comes."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hil_suspension.ecu.config import AFTER_ECU, EcuConfig
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.periodic import dare_gain, periodic_gains
from hil_suspension.ecu.riccati import GainJob, dare_steps, periodic_steps
from hil_suspension.ecu.road_models import VELOCITY_START

DT = 1e-3
PERIOD = 10  # SENS_HEIGHT every 10 ms


def after(**kw) -> Estimator:
    """Issue 14's "after" configuration of the ECU's estimator."""
    return Estimator(dt=DT, **{**EcuConfig(**AFTER_ECU).estimator_options(), **kw})


def test_the_dare_in_steps_is_scipys_solution():
    est = after()
    kf = est.kf
    job = GainJob("dare", None, dare_steps, kf.F, kf.H, kf.Q, kf.R)
    K, P, SI = job.run()
    K0, P0, SI0 = dare_gain(kf.F, kf.H, kf.Q, kf.R)
    assert job.steps > 20  # one doubling iteration (two steps) per cycle, not one solve
    np.testing.assert_allclose(K, K0, rtol=0, atol=1e-9 * np.abs(K0).max())
    np.testing.assert_allclose(P, P0, rtol=0, atol=1e-9 * np.abs(P0).max())
    np.testing.assert_allclose(SI, SI0, rtol=0, atol=1e-9 * np.abs(SI0).max())


def test_the_periodic_steady_state_in_steps_is_the_lifted_dares():
    est = after()
    kf = est.kf
    args = (kf.F, kf.Q, kf.H, kf.R, est._H_defl, est._R_defl, est._D, est._corner_rows, PERIOD)
    g = GainJob("pattern", None, periodic_steps, *args).run()
    g0 = periodic_gains(*args)
    for j in range(PERIOD):
        np.testing.assert_allclose(g.K[j], g0.K[j], rtol=0, atol=1e-9 * g0.K_scale[j])
        np.testing.assert_allclose(g.M[j], g0.M[j], rtol=0, atol=1e-9 * np.abs(g0.M[j]).max())
        np.testing.assert_allclose(g.P_prior[j], g0.P_prior[j], rtol=0, atol=1e-9 * np.abs(g0.P_prior[j]).max())
    np.testing.assert_allclose(g.Mh, g0.Mh, rtol=0, atol=1e-9 * np.abs(g0.Mh).max())


def test_a_copy_of_a_computation_half_way_ends_with_the_same_bits():
    est = after()
    kf = est.kf
    job = GainJob("dare", None, dare_steps, kf.F, kf.H, kf.Q, kf.R)
    for _ in range(11):
        job.step()
    twin = copy.deepcopy(job)
    assert twin.steps == 11 and not twin.done
    for a, b in zip(job.run(), twin.run()):
        np.testing.assert_array_equal(a, b)


def _feed(est: Estimator, n: int, rng: np.random.Generator, height: bool = True) -> None:
    """``n`` cycles of random accelerations, the ride height every PERIOD-th update (counted by the filter)."""
    for _ in range(n):
        k = est.updates
        est.update(rng.normal(0, [0.1, 0.1, 3.0, 3.0]), np.zeros(2))
        if height and k % PERIOD == 0:
            est.update_height(rng.normal(0, 1e-3, 2))
        est.predict(np.zeros(2))


def test_a_new_road_model_in_the_periodic_steady_state_comes_in_steps_at_a_cycle_boundary():
    est = after(adapt={"every": 512}, fade=None)
    est.kf.P = est._gains(PERIOD).P_prior[0].copy()  # from the periodic limit: steady after ~130 cycles
    rng = np.random.default_rng(3)
    _feed(est, 511, rng)
    assert est.steady and est._sched is not None and est._sched.period == PERIOD
    Q_before = est.kf.Q.copy()
    _feed(est, 1, rng)  # the window's last update: new scales, their gains not yet
    assert est.adapter.adaptations == 1 and est._job is not None and est.gain_recomputations == 0
    assert not est.steady_ready()  # the float fast path leaves these cycles to the full path, where the steps run
    twin, twin_rng = copy.deepcopy(est), copy.deepcopy(rng)
    steps = 0
    while est._job is not None:
        np.testing.assert_array_equal(est.kf.Q, Q_before)  # the previous model serves until the new one is in
        assert est.steady
        _feed(est, 1, rng)
        steps += 1
    assert 40 < steps < 200 and est.gain_recomputations == 1 and est.steady
    p, s = est._Q_parts, est.road_scales
    np.testing.assert_allclose(est.kf.Q, p["road"] * s["road"] + p["body"] * s["body"] + p["rest"], rtol=1e-12)
    kf = est.kf
    g0 = periodic_gains(kf.F, kf.Q, kf.H, kf.R, est._H_defl, est._R_defl, est._D, est._corner_rows, PERIOD)
    np.testing.assert_allclose(est._sched.K[3], g0.K[3], rtol=0, atol=1e-9 * g0.K_scale[3])
    # the copy made half-way (its computation replayed to the same step) runs on to the same bits
    _feed(twin, steps, twin_rng)
    np.testing.assert_array_equal(twin.x, est.x)
    np.testing.assert_array_equal(twin.kf.Q, est.kf.Q)


def test_a_late_set_across_a_new_model_is_refused_and_counted():
    est = after(adapt={"every": 512}, fade=None)
    rng = np.random.default_rng(4)
    _feed(est, 512, rng)
    while est._job is not None:
        _feed(est, 1, rng)
    _feed(est, 1, rng)  # one cycle after the new model came in: no history before it
    assert np.isnan(est.update_late(np.zeros(4), np.zeros(2), 2)) and est.late_rejected == 1
    assert np.isfinite(est.update_late(np.zeros(4), np.zeros(2), 1)) and est.late_applied == 1


def test_with_the_ride_height_the_velocity_model_stays():
    est = after()
    _feed(est, 500, np.random.default_rng(1))
    assert est.fallback is None and est.road_model.kind == "velocity"
    assert "fallback" not in est.consistency().get("road_model", {})


def test_without_the_ride_height_the_estimator_falls_back_to_the_displacement_model_and_says_so():
    est = after()
    rng = np.random.default_rng(1)
    _feed(est, 99, rng, height=False)
    assert est.fallback is None and est.road_model.kind == "velocity"
    _feed(est, 1, rng, height=False)  # 0.1 s without a height update
    assert est.road_model.kind == "displacement" and est.adapter is None
    fb = est.consistency()["road_model"]["fallback"]
    assert fb == {"at_update": 100, "from": "velocity", "to": "displacement", "reason": "no ride height for 0.1 s"}
    assert est._job is not None and est._K_ss is None  # the new model's DARE comes in steps
    _feed(est, 100, rng, height=False)
    assert est.finite() and est._job is None and est.gain_jobs == 1
    np.testing.assert_allclose(est._K_ss, dare_gain(est.kf.F, est.kf.H, est.kf.Q, est.kf.R)[0], rtol=0,
                               atol=1e-9 * np.abs(est._K_ss).max())


def test_a_height_sensor_that_goes_silent_later_also_makes_the_fall_back():
    est = after()
    rng = np.random.default_rng(2)
    _feed(est, 300, rng)
    _feed(est, 150, rng, height=False)
    assert est.fallback is not None and est.fallback["at_update"] == 390  # the latest height with update 291, 99 cycles on


def test_no_timeout_no_fall_back():
    est = after(height_timeout=None)
    _feed(est, 300, np.random.default_rng(1), height=False)
    assert est.fallback is None and est.road_model.kind == "velocity"


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_a_bad_height_timeout_is_one_config_error(bad):
    from hil_suspension.dbc.values import ConfigError
    with pytest.raises(ConfigError, match="height_timeout"):
        Estimator(dt=DT, height_timeout=bad)


def test_the_ecu_defaults_are_the_after_configuration_and_the_former_one_is_reachable():
    for opts in (EcuConfig().estimator_options(), EcuConfig(**AFTER_ECU).estimator_options()):
        assert opts["road_model"] == VELOCITY_START and opts["adapt"].groups == ("road",)
        assert opts["accel_model_psd"] == 1e-7 and opts["height_timeout"] == 0.1 and opts["fade"] == 25.0
    old = EcuConfig(road_model="displacement", road_adapt_every=0, model_psd=1e-6, fade=0.0).estimator_options()
    assert (old["road_model"].kind, old["road_model"].std, old["road_model"].tau) == ("displacement", 0.01, 0.025)
    assert old["adapt"] is None and old["accel_model_psd"] == 1e-6 and old["fade"] is None
