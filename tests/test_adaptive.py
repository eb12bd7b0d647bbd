"""The estimator's learnt road model (ecu/adaptive.py) and its fused steady step.

The references are independent of the code under test: filterpy's own ``update_steadystate`` /
``predict_steadystate`` for the fused step, the Riccati fixed point (one exact predict-update cycle
leaves the steady covariance unchanged) for every recomputed gain, and measurements simulated from a
linear model whose process noise is known, for the adaptation's end point.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from hil_suspension.dbc.values import ConfigError
from hil_suspension.ecu.adaptive import MIN_SHARE, AdaptConfig, RoadAdapter
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.ecu.estimator import CHI2_1_MEDIAN, Estimator
from hil_suspension.ecu.road_models import RoadModel

pytestmark = pytest.mark.timeout(120)
DT = 1e-3


def model_stream(est: Estimator, road: float, body: float, n: int, seed: int = 0) -> np.ndarray:
    """``n`` accelerometer vectors from the estimator's own linear model (no input), its process noise
    the configured parts with the road part scaled by ``road`` and the body's model error by ``body``."""
    p = est._Q_parts
    Q = p["road"] * road + p["body"] * body + p["rest"]
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    L = V * np.sqrt(np.clip(w, 0, None))
    rng = np.random.default_rng(seed)
    W = rng.standard_normal((n, Q.shape[0])) @ L.T
    noise = rng.standard_normal((n, 4)) * np.sqrt(np.diag(est.kf.R))
    F, H = est.kf.F, est.kf.H
    x, Z = np.zeros(Q.shape[0]), np.zeros((n, 4))
    for k in range(n):
        Z[k] = H @ x + noise[k]
        x = F @ x + W[k]
    return Z


def steady_from_the_start(adapt: AdaptConfig | None) -> Estimator:
    """An estimator on its steady gain from the first update: its error starts at 0, as the model
    stream's state does, and grows to the steady covariance (a filter that ran the time-varying
    recursion for a few updates has put large errors into the bias states, which the steady gain
    takes minutes to remove)."""
    est = Estimator(dt=DT, adapt=adapt)
    est.steady = True
    return est


def assert_riccati_fixed_point(est: Estimator) -> None:
    """The steady gain and posterior of the filter's current ``Q``: one exact predict-update from the
    steady posterior gives the same posterior and gain back (the DARE, checked without solving it)."""
    kf = est.kf
    F, H, Q, R = kf.F, kf.H, kf.Q, kf.R
    prior = F @ est._P_ss @ F.T + Q
    S = H @ prior @ H.T + R
    K = prior @ H.T @ np.linalg.inv(S)
    post = (np.eye(len(prior)) - K @ H) @ prior
    np.testing.assert_allclose(K, est._K_ss, rtol=1e-7, atol=1e-12 * np.abs(K).max())
    np.testing.assert_allclose(post, est._P_ss, rtol=1e-7, atol=1e-9 * np.abs(post).max())


def test_the_fused_steady_step_equals_filterpys_steady_state_recursion():
    est = Estimator(dt=DT, adapt=None)
    est.steady = True
    ref = KalmanFilter(dim_x=14, dim_z=4, dim_u=2)
    ref.F, ref.B, ref.H, ref.Q, ref.R = est.kf.F, est.kf.B, est.kf.H, est.kf.Q, est.kf.R
    ref.K = est._K_ss.copy()
    rows = est._corner_rows
    rng = np.random.default_rng(7)
    u_prev = np.zeros(2)
    for _ in range(300):
        accel, u = rng.normal(0, 2.0, 4), rng.normal(0, 500.0, 2)
        nis = est.update(accel, u_prev)
        ref.update_steadystate((accel - est.model.D_acc @ u_prev).reshape(4, 1))
        scale = np.abs(ref.x).max()
        np.testing.assert_allclose(est.x, ref.x[:, 0], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(est.kf.y[:, 0], ref.y[:, 0], rtol=0, atol=1e-12 * np.abs(ref.y).max())
        y = ref.y[:, 0]
        assert nis == pytest.approx(y @ est._SI_ss @ y, rel=1e-12)
        est.corner_estimate()
        np.testing.assert_allclose(est.last_quantities, rows @ ref.x[:, 0], rtol=0,
                                   atol=1e-12 * np.abs(rows @ ref.x[:, 0]).max())
        est.predict(u)
        ref.predict_steadystate(u=u.reshape(2, 1))
        np.testing.assert_allclose(est.x, ref.x[:, 0], rtol=0, atol=1e-12 * np.abs(ref.x).max())
        u_prev = u
    # a prediction without an update: the quantities come from the predicted state, not the last update's
    est.corner_estimate()
    np.testing.assert_allclose(est.last_quantities, rows @ ref.x[:, 0], rtol=0, atol=1e-12 * np.abs(rows @ ref.x).max())


def test_covariance_matching_learns_a_road_eight_times_weaker_than_configured():
    # the finding of issue 14: the wheel channels need 1/8 of the configured road intensity
    est = steady_from_the_start(AdaptConfig(every=512))
    for z in model_stream(est, road=0.125, body=1.0, n=8192 + 200):  # +200: the last window's gains come in steps
        est.update(z, np.zeros(2))
        est.predict(np.zeros(2))
    s = est.road_scales
    assert 0.125 / 1.4 < s["road"] < 0.125 * 1.4, s
    assert 0.7 < s["body"] < 1.4, s
    assert est.steady and est.gain_recomputations >= 2  # the model changed in the steady state ...
    assert_riccati_fixed_point(est)  # ... and the steady gain is the DARE gain of the model learnt
    p = est._Q_parts
    np.testing.assert_allclose(est.kf.Q, p["road"] * s["road"] + p["body"] * s["body"] + p["rest"], rtol=1e-12)
    rm = est.consistency()["road_model"]
    assert rm["scales"] == s and rm["adaptations"] >= 2 and rm["steady_gain_recomputations"] == est.gain_recomputations


def test_a_matching_road_is_left_alone_and_the_gain_not_recomputed():
    est = steady_from_the_start(AdaptConfig(every=1024, band=0.1))
    for z in model_stream(est, road=1.0, body=1.0, n=4096, seed=3):
        est.update(z, np.zeros(2))
        est.predict(np.zeros(2))
    assert est.adapter.windows == 4
    assert est.road_scales == {"road": 1.0, "body": 1.0} and est.gain_recomputations == 0


def test_adaptation_before_the_switch_moves_the_switchs_target_and_the_switch_takes_the_new_gain():
    # windows of 128 updates; a new target restarts the count of calm updates, so the switch comes
    # 300 updates after the last change of the model
    est = Estimator(dt=DT, steady_tol=10.0, steady_cycles=300, adapt=AdaptConfig(every=128, band=0.3))
    Z = model_stream(est, road=0.125, body=1.0, n=4000, seed=5)
    for k, z in enumerate(Z):
        est.update(z, np.zeros(2))
        if est.steady:
            break
        est.predict(np.zeros(2))
    assert est.steady and est.steady_at > 300
    assert est.adapter.adaptations >= 2 and est.gain_recomputations == 0  # all before the switch
    assert est.road_scales["road"] < 0.5
    np.testing.assert_array_equal(est.kf.K, est._K_ss)  # the switch took the gain of the current model
    assert_riccati_fixed_point(est)
    for z in Z[k + 1:k + 300]:  # and the steady path goes on with it
        est.predict(np.zeros(2))
        est.update(z, np.zeros(2))
    assert est.steady


def test_a_fixed_road_model_is_what_a_user_can_ask_for():
    est = steady_from_the_start(None)
    Q0 = est.kf.Q.copy()
    for z in model_stream(est, road=0.125, body=1.0, n=2048, seed=1):
        est.update(z, np.zeros(2))
        est.predict(np.zeros(2))
    np.testing.assert_array_equal(est.kf.Q, Q0)
    assert "road_model" not in est.consistency()


def test_reading_the_nis_changes_nothing_in_the_filter():
    a, b = steady_from_the_start(AdaptConfig(every=256)), steady_from_the_start(AdaptConfig(every=256))
    for k, z in enumerate(model_stream(a, road=0.2, body=1.0, n=1500, seed=2)):
        for est in (a, b):
            est.update(z, np.zeros(2))
            est.predict(np.zeros(2))
        if k % 100 == 0:
            b.channels.sums()  # as the estimation table does at its window's start
            b.consistency()
    np.testing.assert_array_equal(a.x, b.x)
    assert a.road_scales == b.road_scales and a.adapter.windows == b.adapter.windows


def test_the_adapter_steps_toward_a_mean_ratio_of_one_within_its_limits():
    r = RoadAdapter(AdaptConfig(every=100, band=0.05, gain=0.5, lo=0.1, hi=10.0))
    r.add(np.full(4, 100.0), np.array([100.0, 100.0, 150.0, 150.0]))  # body in band, wheels 1.5x
    assert r.due
    assert r.take() == {"road": pytest.approx(1.25), "body": 1.0}  # 1 + 0.5 (1.5 - 1): within 2x, gain's part
    r.add(np.full(4, 100.0), np.full(4, 1e4))  # 100x: the whole step, clipped to 4 per window
    assert r.take() == {"road": pytest.approx(5.0), "body": pytest.approx(4.0)}
    r.add(np.full(4, 100.0), np.full(4, 1e4))
    assert r.take()["road"] == 10.0  # the upper limit
    r.add(np.full(4, 50.0), np.full(4, 50.0))
    assert not r.due


def test_only_the_groups_asked_for_adapt():
    r = RoadAdapter(AdaptConfig(every=100, groups=("road",)))
    r.add(np.full(4, 100.0), np.full(4, 300.0))  # both groups 3x off
    assert r.take() == {"road": pytest.approx(3.0), "body": 1.0}  # the body's model error stays as configured
    with pytest.raises(ConfigError, match="adapt groups"):
        AdaptConfig(groups=("road", "wheels"))


def test_the_step_is_divided_by_the_share_of_s_that_is_not_sensor_noise():
    """``S = R + s Q_part``: a window ratio ``r`` of sample to predicted ``S`` is met by the scale
    ``1 + (r - 1) / share`` with ``share = s Q_part / S`` (solved by hand for R = 3, Q_part = 1, s = 1)."""
    r = RoadAdapter(AdaptConfig(every=100, band=0.05, gain=1.0))
    sample = 3.0 + 0.4  # the truth's S: R + 0.4
    ratio = sample / (3.0 + 1.0)
    r.add(np.full(4, 100.0), np.array([100.0, 100.0, 100 * ratio, 100 * ratio]))
    assert r.take({"road": 1.0 / 4.0, "body": 1.0})["road"] == pytest.approx(0.4)
    r.add(np.full(4, 100.0), np.array([100.0, 100.0, 90.0, 90.0]))  # a share near 0 counts as MIN_SHARE
    assert r.take({"road": 1e-6})["road"] == pytest.approx(0.4 * (1.0 - 0.1 / MIN_SHARE))


def test_an_attack_raises_the_road_scale_within_a_block():
    r = RoadAdapter(AdaptConfig(every=128, block=32, attack=4.0))
    r.add(np.full(4, 32.0), np.array([32.0, 32.0, 32.0, 32.0]))
    assert not r.due
    r.add(np.full(4, 32.0), np.array([32.0, 32.0, 320.0, 320.0]))  # a block of wheel NIS 10
    assert r.due and r.take({"road": 0.5}) == {"road": pytest.approx(19.0), "body": 1.0}  # 1 + 9 / 0.5
    assert r.attacks == 1 and not r.due and r.windows == 0
    assert AdaptConfig().attack == 0  # off by default


def test_the_road_scale_steers_the_wheel_nis_to_its_target():
    r = RoadAdapter(AdaptConfig(every=100, band=0.05, gain=1.0, road_target=0.13))
    r.add(np.full(4, 100.0), np.array([100.0, 100.0, 13.0, 13.0]))  # wheels at the target: nothing changes
    assert r.take() is None and r.last_ratios["road"] == pytest.approx(1.0)
    r.add(np.full(4, 100.0), np.array([100.0, 100.0, 26.0, 26.0]))  # twice the target: twice the intensity
    assert r.take() == {"road": pytest.approx(2.0), "body": 1.0}


@pytest.mark.parametrize("kw", [{"every": 10}, {"gain": 1.5}, {"gain": 0}, {"lo": 2.0}, {"hi": 0.5}, {"band": -1},
                                {"road_target": 0}, {"block": 4}, {"every": 100, "block": 200}, {"attack": 1.2}])
def test_bad_adaptation_settings_are_one_config_error(kw):
    with pytest.raises(ConfigError):
        AdaptConfig(**kw)
    with pytest.raises(ConfigError):
        Estimator(dt=DT, adapt=kw)


@pytest.mark.parametrize("adapt", [3, {"window": 100}])
def test_an_adapt_that_is_no_config_is_one_config_error(adapt):
    with pytest.raises(ConfigError, match="adapt"):
        Estimator(dt=DT, adapt=adapt)


def test_the_ecu_config_learns_the_road_model_by_default_and_keeps_it_fixed_when_asked():
    # the ECU's default is issue 14's "after": the road model learnt (road_adapt_every 1024); 0 keeps it fixed
    assert EcuConfig().estimator_options()["adapt"] == AdaptConfig(1024, 0.05, groups=("road",))
    fixed = EcuConfig(road_model="displacement", road_adapt_every=0).estimator_options()
    assert fixed["adapt"] is None and fixed["road_model"] == RoadModel(EcuConfig().road_std, EcuConfig().road_tau)
    assert Estimator(dt=DT).adapter is None  # the Estimator class's own default is the fixed model
    assert EcuConfig(road_adapt_every=2048, road_adapt_band=0.1).estimator_options()["adapt"] == AdaptConfig(
        2048, 0.1, groups=("road",))
    with pytest.raises(ConfigError, match="road_adapt_every"):
        EcuConfig(road_adapt_every=10)


def test_the_chi_square_median_constant_is_scipys():
    assert CHI2_1_MEDIAN == pytest.approx(float(chi2.ppf(0.5, 1)), rel=1e-14)


def test_the_ecus_help_imports_neither_filterpy_nor_scipy():
    code = ("import runpy, sys\nsys.argv = ['ecu', '--help']\ntry:\n    runpy.run_module('hil_suspension.ecu', "
            "run_name='__main__')\nexcept SystemExit:\n    pass\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'filterpy', 'scipy'}), file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=100)
    assert r.stderr.strip().splitlines()[-1] == "[]", r.stderr[-500:]
