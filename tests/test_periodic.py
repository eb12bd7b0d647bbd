"""The estimator's periodic steady state with the ride height (``ecu/periodic.py``), against filterpy's
full Kalman recursion fed the same measurements: the lifted-DARE solution is the fixed point of that
recursion, and the fused periodic path (its switch, its phases, its leaving and coming back when the
pattern breaks) gives filterpy's estimates to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from hil_suspension.ecu.estimator import Estimator

pytestmark = pytest.mark.timeout(60)

DT = 1e-3
PERIOD = 10  # SENS_HEIGHT's cycle over SENS_FRONT's in the packaged DBC


def _reference(est: Estimator, P0: np.ndarray) -> KalmanFilter:
    """filterpy's filter with the estimator's model, from ``P0``."""
    kf = KalmanFilter(dim_x=est.kf.dim_x, dim_z=4, dim_u=2)
    kf.F, kf.B, kf.H, kf.Q, kf.R = est.kf.F, est.kf.B, est.kf.H, est.kf.Q, est.kf.R
    kf.P = P0.copy()
    return kf


def test_the_packaged_dbc_sends_the_height_every_tenth_sensor_cycle():
    from hil_suspension.dbc import Contract

    c = Contract.load()
    assert c.cycle_time_s("SENS_HEIGHT") / c.cycle_time_s("SENS_FRONT") == pytest.approx(PERIOD)


def _run(est: Estimator, n: int, breaks: tuple[int, int, int], seed: int, ref: KalmanFilter | None = None):
    """``n`` cycles of the default pattern (height every tenth cycle) with a drop, a missing and an
    extra height update at the cycles ``breaks``; the estimates, filterpy's (``ref``), and whether
    the estimator was steady, after each cycle's prediction; its ``P`` (and filterpy's) after each break."""
    drop, missing, extra = breaks
    rng = np.random.default_rng(seed)
    dim = est.kf.dim_x
    xs, xr, steady = np.zeros((n, dim)), np.zeros((n, dim)), np.zeros(n, bool)
    handed = {}
    u = np.zeros(2)
    for k in range(n):
        accel, height = rng.normal(0, 0.3, 4), rng.normal(0, 2e-4, 2)
        if k != drop:
            est.update(accel, u)
            if ref is not None:
                ref.update((accel - est._D @ u).reshape(4, 1))
        if (k % PERIOD == 0 and k != missing) or k == extra:
            est.update_height(height)
            if ref is not None:
                ref.update(height.reshape(2, 1), R=est._R_defl, H=est._H_defl)
        est.corner_estimate()
        u = rng.normal(0, 300, 2)
        est.predict(u)
        steady[k] = est.steady
        xs[k] = est.x
        if ref is not None:
            ref.predict(u=u.reshape(2, 1))
            xr[k] = ref.x[:, 0]
            if k in breaks:
                handed[k] = (est.kf.P.copy(), ref.P.copy())
    return xs, xr, steady, handed


def test_periodic_limit_is_filterpys_fixed_point_and_the_steady_path_matches_the_full_recursion():
    est = Estimator(dt=DT, steady_tol=1e-9, steady_cycles=30, max_lag=0)
    g = est._gains(PERIOD)
    assert g is not None and g.period == PERIOD
    # both start at the periodic prior of phase 0 (the lifted DARE's solution): filterpy's gains must
    # stay the periodic limit's if that is the fixed point of its recursion
    est.kf.P = g.P_prior[0].copy()
    ref = _reference(est, g.P_prior[0])
    n, breaks = 3000, (2003, 2220, 2505)
    gain_err = 0.0
    for k in range(40):  # filterpy alone, one gain per phase against the limit's
        ref.update(np.zeros((4, 1)))
        gain_err = max(gain_err, float(np.max(np.abs(ref.K - g.K[k % PERIOD])) / np.max(np.abs(g.K[k % PERIOD]))))
        if k % PERIOD == 0:
            ref.update(np.zeros((2, 1)), R=est._R_defl, H=est._H_defl)
            gain_err = max(gain_err, float(np.max(np.abs(ref.K - g.Kh)) / np.max(np.abs(g.Kh))))
        ref.predict(u=np.zeros((2, 1)))
    print(f"filterpy's gains against the periodic limit over 4 periods: max relative {gain_err:.2e}")
    assert gain_err < 1e-9
    np.testing.assert_allclose(ref.P, g.P_prior[0], rtol=0, atol=1e-10 * np.abs(g.P_prior[0]).max())
    ref = _reference(est, g.P_prior[0])
    xs, xr, steady, handed = _run(est, n, breaks, 7, ref)
    first = int(np.argmax(steady))
    assert steady[first] and first < 60  # 30 calm updates after the second height update
    assert steady[first:breaks[0]].all()
    for k in breaks:  # each break leaves at once, with the covariance filterpy has there
        assert steady[k - 1] or k != breaks[0]
        assert not steady[k], k
        P, P_ref = handed[k]
        np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-9 * np.abs(P_ref).max())
    err = np.max(np.abs(xs - xr), axis=0) / np.max(np.abs(xr), axis=0)
    print(f"steady from cycle {first}; estimate against filterpy's full recursion over {n} cycles: "
          f"max relative {err.max():.2e}")
    assert err.max() < 1e-9


def test_from_the_prior_the_default_pattern_reaches_the_periodic_steady_state_and_comes_back_after_breaks():
    """The default configuration's path (a filter started from its prior, the height every tenth cycle):
    it switches, its covariance in the steady state is the periodic limit's, a drop, a missing and an
    extra height update each leave it, and it comes back once the pattern has held again."""
    est = Estimator(dt=DT, steady_tol=1.0, max_lag=0)
    n, breaks = 4000, (2003, 2620, 3305)
    xs, _, steady, _ = _run(est, n, breaks, 2)
    first = int(np.argmax(steady))
    print(f"from the prior: steady from cycle {first}")
    assert steady[first] and first < breaks[0] - 100
    for k, until in zip(breaks, breaks[1:] + (n,)):
        assert steady[k - 1] and not steady[k], k
        back = k + int(np.argmax(steady[k:until]))
        assert steady[back:until].all() and back < until - 50, k
        print(f"pattern broken at cycle {k}: steady again from cycle {back}")
    assert est.steady and est._sched is not None and est._sched.period == PERIOD
    # at the height phase's end, the estimate's covariance is the periodic limit's
    g = est._sched
    est.update(np.zeros(4), np.zeros(2))
    while est._sphase != 0:
        est.predict(np.zeros(2))
        est.update(np.zeros(4), np.zeros(2))
    est.update_height(np.zeros(2))
    cov = np.asarray(est.quantity_covariance(predictions=0)["covariance"])
    want = est._corner_rows @ g.P_post_h @ est._corner_rows.T
    np.testing.assert_allclose(cov, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    assert est.consistency()["steady_state_from_update"] == est.steady_at
