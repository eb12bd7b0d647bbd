"""Tests of hil_suspension.sim.offline: closed-loop stability and simulation against independent references.

References built here, not taken from the code: the paper's quarter-car matrices typed
by hand (eq. 17, 19, 9), the half car's M, C, K from the free-body diagram, feedback
gains written out from the state layouts, scipy.signal.cont2discrete for the ZOH
discretisation, scipy.signal.dlsim for the closed-loop response, a hand-written
stepping loop for a nonlinear law, and scipy.signal.freqresp for the exact
steady-state response to a sine road.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.model import HalfState, QuarterState, half_car, quarter_car
from hil_suspension.plant.params import GRAVITY, HALF_CARS, QUARTER_CARS, HalfCarParams, QuarterCarParams
from hil_suspension.plant.road import PaperRandomRoad, SineRoad
from hil_suspension.cli import main
from hil_suspension.dbc import Contract
from hil_suspension.dbc.values import ConfigError
from hil_suspension.sim import paper, sweep
from hil_suspension.sim.offline import UnstableError, close_loop, contract_dt, run_offline, simulate

# the paper's eq. 17, 19, 9 typed by hand; states [zs-zu, zs', zu-zr, zu']
from test_model import paper_quarter_matrices as paper_quarter

DT = 1e-3


# ---------------------------------------------------------------------------------------------
# independent references


def quarter_K(g_body: float = 0.0, g_wheel: float = 0.0, g_tire: float = 0.0):
    """u = K x + Kr w for F = g_body zs' + g_wheel zu' + g_tire (zu' - zr') (x2 = zs', x4 = zu')."""
    K = np.array([[0.0, g_body, 0.0, g_wheel + g_tire]])
    Kr = np.array([[-g_tire]])
    return K, Kr


def half_K(p: HalfCarParams, g_body: float = 0.0, g_wheel: float = 0.0, g_tire: float = 0.0):
    """Same per corner on the half car's layout: body point velocity z' -+ l theta'."""
    K = np.zeros((2, 8))
    K[0, HalfState.HEAVE_VEL], K[0, HalfState.PITCH_RATE] = g_body, -g_body * p.lf
    K[1, HalfState.HEAVE_VEL], K[1, HalfState.PITCH_RATE] = g_body, g_body * p.lr
    K[0, HalfState.WHEEL_VEL_F] = g_wheel + g_tire
    K[1, HalfState.WHEEL_VEL_R] = g_wheel + g_tire
    return K, -g_tire * np.eye(2)


def half_mck(p: HalfCarParams):
    """M, C, K in q = [z, theta, zu_f, zu_r] and the actuator input matrix G (M q'' + ... = G u)."""
    M = np.diag([p.ms, p.pitch_inertia, p.mt_f, p.mt_r])
    a_f = np.array([1.0, -p.lf, -1.0, 0.0])
    a_r = np.array([1.0, p.lr, 0.0, -1.0])
    e_f, e_r = np.eye(4)[2], np.eye(4)[3]
    K = (p.ks_f * np.outer(a_f, a_f) + p.ks_r * np.outer(a_r, a_r)
         + p.kt_f * np.outer(e_f, e_f) + p.kt_r * np.outer(e_r, e_r))
    C = p.bs_f * np.outer(a_f, a_f) + p.bs_r * np.outer(a_r, a_r)
    G = np.column_stack([a_f, a_r])  # force up on the body point, down on the wheel
    return M, C, K, G


def discrete(A, B, dt=DT):
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(A.shape[0]), np.zeros((A.shape[0], B.shape[1]))),
                                      dt, method="zoh")
    return Ad, Bd


def max_real(A):
    return float(np.max(np.linalg.eigvals(A).real))


def critical_groundhook_gain(p: QuarterCarParams) -> float:
    """Bisection on the continuous closed-loop eigenvalues of A + B c e4^T."""
    A, B, _ = paper_quarter(p)

    def unstable(c):
        return max_real(A + B @ quarter_K(g_wheel=c)[0]) >= 0.0

    lo, hi = 0.0, 50_000.0
    assert not unstable(lo) and unstable(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return 0.5 * (lo + hi)


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def paper_road(n_wheels=1, seconds=4.0, dt=DT, delay_steps=0, seed=3):
    road = PaperRandomRoad(std=0.01, hold=0.05, seed=seed)
    n = int(round(seconds / dt))
    delays = [0.0] if n_wheels == 1 else [0.0, delay_steps * dt]
    return road.profiles(dt, n, delays)


# ---------------------------------------------------------------------------------------------
# stability of ground-hook


def test_groundhook_5000_iwm_quarter_car_is_stable():
    p = QUARTER_CARS["iwm"]
    loop = close_loop(quarter_car(p), make_law("groundhook", c_grd=5000.0), DT)
    assert loop.stability.stable
    assert loop.stability.linear
    A, B, _ = paper_quarter(p)
    K, _ = quarter_K(g_wheel=5000.0)
    np.testing.assert_allclose(loop.K, K)
    assert max_real(A + B @ K) < 0
    assert loop.stability.max_real_part == pytest.approx(max_real(A + B @ K), rel=1e-9)
    # the sampled loop, discretised independently
    Ad, Bd = discrete(A, B)
    rho = np.max(np.abs(np.linalg.eigvals(Ad + Bd @ K)))
    assert rho < 1
    assert loop.stability.spectral_radius == pytest.approx(rho, rel=1e-12)


@pytest.mark.parametrize("name", ["normal", "iwm"])
def test_groundhook_critical_gain_quarter_car(name):
    p = QUARTER_CARS[name]
    c_crit = critical_groundhook_gain(p)
    # DOMAIN.md's estimate bs (ks + kt) / ks = 11 000 N s/m; the exact edge is ~10 % lower
    assert 0.8 * 11_000 < c_crit < 1.05 * 11_000
    model = quarter_car(p)
    below = close_loop(model, make_law("groundhook", c_grd=0.995 * c_crit), DT)
    above = close_loop(model, make_law("groundhook", c_grd=1.005 * c_crit), DT)
    assert below.stability.stable, below.stability.describe()
    assert not above.stability.stable, above.stability.describe()
    assert above.stability.max_real_part > 0
    assert "UNSTABLE" in above.stability.describe()
    assert above.stability.to_dict()["stable"] is False
    # it is the body mode that goes unstable (~1 Hz), not the wheel hop
    unstable_modes = [m for m in above.stability.modes() if m["real"] > 0]
    assert unstable_modes and all(0.5 < m["freq_hz"] < 2.0 for m in unstable_modes)


@pytest.mark.parametrize("name", ["normal", "iwm"])
def test_groundhook_10000_half_car_is_unstable(name):
    p = HALF_CARS[name]
    law = make_law("groundhook", c_grd=10_000.0)
    loop = close_loop(half_car(p), law, DT)
    assert not loop.stability.stable
    # independent: second-order model with u = c_grd * [zu_f', zu_r']
    M, C, K, G = half_mck(p)
    E = np.zeros((2, 4))
    E[0, 2] = E[1, 3] = 1.0
    Mi = np.linalg.inv(M)
    A_cl = np.block([[np.zeros((4, 4)), np.eye(4)], [-Mi @ K, -Mi @ (C - 10_000.0 * G @ E)]])
    assert max_real(A_cl) > 0
    assert loop.stability.max_real_part == pytest.approx(max_real(A_cl), rel=1e-6)
    with pytest.raises(UnstableError, match="unstable"):
        simulate(loop, paper_road(2))
    run = run_offline(p, law, PaperRandomRoad(), duration=1.0, dt=DT)
    assert run.metrics is None and run.result is None
    assert not run.stable
    # the edge, by bisection on the hand-built loop, lies just below the paper's 10 000
    def a_cl(c):
        return np.block([[np.zeros((4, 4)), np.eye(4)], [-Mi @ K, -Mi @ (C - c * G @ E)]])

    lo, hi = 0.0, 10_000.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if max_real(a_cl(mid)) >= 0 else (mid, hi)
    assert 8_000.0 < lo < 10_000.0
    assert close_loop(half_car(p), make_law("groundhook", c_grd=0.99 * lo), DT).stability.stable
    assert not close_loop(half_car(p), make_law("groundhook", c_grd=1.01 * lo), DT).stability.stable
    # and at 5000 the same half car is stable and simulated
    ok = run_offline(p, make_law("groundhook", c_grd=5000.0), PaperRandomRoad(), duration=1.0, dt=DT)
    assert ok.stable and ok.metrics is not None
    assert np.isfinite(ok.metrics["tire_deflection_rms_front"])


# ---------------------------------------------------------------------------------------------
# simulate() against dlsim and against the stepping path


LINEAR_CASES = {
    "skyhook": (dict(c_sky=2500.0), dict(g_body=-2500.0)),
    "groundhook": (dict(c_grd=3000.0), dict(g_wheel=3000.0)),
    "groundhook_road": (dict(c_grd=3000.0), dict(g_tire=3000.0)),
    "hybrid": (dict(c_sky=2000.0, c_grd=4000.0, alpha=0.3), dict(g_body=-0.3 * 2000.0, g_wheel=0.7 * 4000.0)),
    "passive": ({}, {}),
}


@pytest.mark.parametrize("name", sorted(LINEAR_CASES))
@pytest.mark.parametrize("car", ["normal", "iwm"])
def test_quarter_car_simulate_matches_dlsim(name, car):
    p = QUARTER_CARS[car]
    law_gains, fb = LINEAR_CASES[name]
    zr = paper_road(1)
    loop = close_loop(quarter_car(p), make_law(name, **law_gains), DT)
    assert loop.is_linear
    outs = ["tire_deflection_wheel", "susp_deflection_wheel", "body_accel", "wheel_vel_wheel"]
    res = simulate(loop, zr, outs)

    A, B, L = paper_quarter(p)
    K, Kr = quarter_K(**fb)
    Ad, Bd = discrete(A, np.hstack([B, L]))
    Gu, Gr = Bd[:, :1], Bd[:, 1:]
    ms, ks, bs = p.ms, p.ks, p.bs
    # outputs y = C x + D w with u = K x + Kr w; body accel by hand (-ks x1 - bs x2 + bs x4 + u)/ms
    Cacc = np.array([[-ks / ms, -bs / ms, 0.0, bs / ms]]) + K / ms
    Cy = np.vstack([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], Cacc, [0.0, 0.0, 0.0, 1.0], K])
    Dy = np.vstack([[0.0], [0.0], Kr / ms, [0.0], Kr])
    w = np.diff(zr[0]) / DT
    _, y, _ = signal.dlsim((Ad + Gu @ K, Gr + Gu @ Kr, Cy, Dy, DT), w)
    for i, o in enumerate(outs):
        assert rel_err(res[o], y[:, i]) < 1e-9, o
    np.testing.assert_allclose(res.forces[0], y[:, 4], rtol=0, atol=1e-9 * max(np.max(np.abs(y[:, 4])), 1.0))
    assert res.t[1] - res.t[0] == pytest.approx(DT) and len(res.t) == len(w)


@pytest.mark.parametrize("name", ["skyhook", "groundhook_road", "hybrid"])
def test_half_car_simulate_matches_dlsim(name):
    p = HALF_CARS["iwm"]
    law_gains, fb = LINEAR_CASES[name]
    zr = paper_road(2, delay_steps=120)  # wheelbase 2.4 m at 20 m/s
    loop = close_loop(half_car(p), make_law(name, **law_gains), DT)
    outs = ["tire_deflection_front", "tire_deflection_rear", "pitch_rate"]
    res = simulate(loop, zr, outs)

    # continuous half car from M, C, K in absolute coordinates q, with the road displacement
    # (measured from its initial height) as two extra integrator states entering through the tyres
    M, C, K2, G = half_mck(p)
    Mi = np.linalg.inv(M)
    # state xi = [q (4), q' (4), zr (2)], inputs [u (2), w (2)]
    Tz = np.zeros((4, 2))
    Tz[2, 0], Tz[3, 1] = p.kt_f, p.kt_r  # tyre force kt*zr on each wheel
    A = np.zeros((10, 10))
    A[:4, 4:8] = np.eye(4)
    A[4:8, :4] = -Mi @ K2
    A[4:8, 4:8] = -Mi @ C
    A[4:8, 8:] = Mi @ Tz
    B = np.zeros((10, 4))
    B[4:8, :2] = Mi @ G
    B[8:, 2:] = np.eye(2)
    # feedback in q-space: body point velocity z' -+ l theta', wheel velocity, tyre rate zu' - w
    g_b, g_w, g_t = (fb.get(k, 0.0) for k in ("g_body", "g_wheel", "g_tire"))
    Kq = np.zeros((2, 10))
    Kq[0, 4:6] = g_b * np.array([1.0, -p.lf])
    Kq[1, 4:6] = g_b * np.array([1.0, p.lr])
    Kq[0, 6] = Kq[1, 7] = g_w + g_t
    Kw = -g_t * np.eye(2)
    Ad, Bd = discrete(A, B)
    Gu, Gr = Bd[:, :2], Bd[:, 2:]
    Cy = np.zeros((3, 10))
    Cy[0, 2], Cy[0, 8] = 1.0, -1.0  # zu_f - zr_f
    Cy[1, 3], Cy[1, 9] = 1.0, -1.0
    Cy[2, 5] = 1.0
    W = np.diff(zr, axis=1) / DT
    _, y, _ = signal.dlsim((Ad + Gu @ Kq, Gr + Gu @ Kw, Cy, np.zeros((3, 2)), DT), W.T)
    for i, o in enumerate(outs):
        assert rel_err(res[o], y[:, i]) < 1e-8, o
    # the hand-built K in the model's layout is the loop's
    Kh, Krh = half_K(p, g_b, g_w, g_t)
    np.testing.assert_allclose(loop.K, Kh, atol=1e-12)
    np.testing.assert_allclose(loop.Kr, Krh, atol=1e-12)


@pytest.mark.parametrize("vehicle", ["quarter", "half"])
@pytest.mark.parametrize("tau", [0.0, 0.01])
def test_modal_path_matches_stepping_path(vehicle, tau):
    if vehicle == "quarter":
        model, zr = quarter_car(QUARTER_CARS["iwm"]), paper_road(1, seconds=3.0)
    else:
        model, zr = half_car(HALF_CARS["normal"]), paper_road(2, seconds=3.0, delay_steps=120)
    act = Actuator(tau=tau)
    lin = close_loop(model, make_law("hybrid", c_sky=2500.0, c_grd=3000.0, alpha=0.6), DT, act)
    # f_max far above any force: never clips, but the law is no longer linear -> stepped
    step = close_loop(model, make_law("hybrid", c_sky=2500.0, c_grd=3000.0, alpha=0.6, f_max=1e12), DT, act)
    assert lin.is_linear and not step.is_linear and step.K is None
    names = [n for n in model.outputs if not n.startswith("tire_deflection_rate")]
    a, b = simulate(lin, zr, names), simulate(step, zr, names)
    for n in names:
        assert rel_err(a[n], b[n]) < 1e-9, n
    assert rel_err(a.forces, b.forces) < 1e-9
    assert np.max(np.abs(a.forces)) > 10.0  # the law really acted


def test_modal_chunks_carry_the_modal_state(monkeypatch):
    """The single run's outputs come from the modal states chunk by chunk: chunks that do not divide
    the run (and a one-sample last chunk) give the stepped path's outputs and forces."""
    from hil_suspension.sim import offline

    model, zr = half_car(HALF_CARS["iwm"]), paper_road(2, seconds=1.501, delay_steps=120)
    lin = close_loop(model, make_law("groundhook", c_grd=4000.0), DT, Actuator(tau=0.01))
    step = close_loop(model, make_law("groundhook", c_grd=4000.0, f_max=1e12), DT, Actuator(tau=0.01))
    n = zr.shape[1] - 1
    monkeypatch.setattr(offline, "MODAL_CHUNK", (n - 1) // 3)  # four chunks, the last of one sample
    assert n % offline.MODAL_CHUNK == 1
    a, b = simulate(lin, zr), simulate(step, zr)
    for name in a.outputs:
        assert rel_err(a[name], b[name]) < 1e-9, name
    assert rel_err(a.forces, b.forces) < 1e-9


@pytest.mark.parametrize("tau", [0.0, 0.015])
def test_body_accel_output_includes_delivered_force(tau):
    """Newton on the body, by hand: ms zs'' = -ks s - bs (zs' - zu') + f, f the delivered force."""
    p = QUARTER_CARS["iwm"]
    zr = paper_road(1, seconds=2.0)
    loop = close_loop(quarter_car(p), make_law("skyhook", c_sky=3000.0), DT, Actuator(tau=tau))
    res = simulate(loop, zr, ["body_accel", "susp_deflection_wheel", "body_vel_wheel", "wheel_vel_wheel"])
    f = res.forces[0]
    acc = (-p.ks * res["susp_deflection_wheel"]
           - p.bs * (res["body_vel_wheel"] - res["wheel_vel_wheel"]) + f) / p.ms
    assert rel_err(res["body_accel"], acc) < 1e-10
    if tau:
        # the lagged force is not the instantaneous command -c zs'
        assert rel_err(f, -3000.0 * res["body_vel_wheel"]) > 1e-2
    else:
        assert rel_err(f, -3000.0 * res["body_vel_wheel"]) < 1e-12


def test_user_law_by_import_path_matches_builtin():
    model = quarter_car(QUARTER_CARS["normal"])
    zr = paper_road(1, seconds=2.0)
    a = simulate(close_loop(model, make_law("skyhook", c_sky=1800.0), DT), zr, ["body_accel"])
    b = simulate(close_loop(model, make_law("_user_law:HalfSkyhook", c=1800.0), DT), zr, ["body_accel"])
    assert rel_err(b["body_accel"], a["body_accel"]) < 1e-9


@pytest.mark.parametrize("p, tau", [(HALF_CARS["iwm"], 0.0),
                                    (HalfCarParams(lf=1.2, lr=1.2), 0.0),  # symmetric: repeated modes
                                    (HalfCarParams(lf=1.2, lr=1.2), 0.01)],
                         ids=["iwm", "symmetric", "symmetric-lag"])
def test_decoupled_half_car_with_skyhook_is_two_quarter_cars(p, tau):
    """I = ms lf lr decouples the corners; sky-hook acts per corner on the body point.

    Each corner is then a quarter car carrying ms * (other lever) / wheelbase (ms/2 when
    lf = lr); the symmetric car has every mode twice, a test of the modal solution.
    """
    assert p.pitch_inertia == pytest.approx(p.ms * p.lf * p.lr)
    L = p.lf + p.lr
    law = make_law("skyhook", c_sky=2000.0)
    act = Actuator(tau=tau)
    zr = paper_road(2, seconds=3.0, delay_steps=0, seed=5)
    zr[1] = paper_road(1, seconds=3.0, seed=9)[0]  # a different road under the rear wheel
    half = simulate(close_loop(half_car(p), law, DT, act), zr,
                    ["tire_deflection_front", "tire_deflection_rear", "body_accel_front", "body_accel_rear"])
    for i, (c, share) in enumerate([("front", p.lr / L), ("rear", p.lf / L)]):
        q = QuarterCarParams(ms=p.ms * share, mu=p.mu_f, mi=p.mi_f, ks=p.ks_f, bs=p.bs_f, kt=p.kt_f)
        quarter = simulate(close_loop(quarter_car(q), law, DT, act), zr[i:i + 1],
                           ["tire_deflection_wheel", "body_accel"])
        assert rel_err(half[f"tire_deflection_{c}"], quarter["tire_deflection_wheel"]) < 1e-8
        assert rel_err(half[f"body_accel_{c}"], quarter["body_accel"]) < 1e-8


# ---------------------------------------------------------------------------------------------
# semi-active


@pytest.mark.parametrize("car", ["normal", "iwm"])
def test_semi_active_skyhook_is_dissipative_in_a_run(car):
    p = QUARTER_CARS[car]
    c = 2500.0
    zr = paper_road(1, seconds=4.0)
    loop = close_loop(quarter_car(p), make_law("skyhook", c_sky=c, semi_active=True), DT)
    res = simulate(loop, zr, ["body_vel_wheel", "wheel_vel_wheel", "tire_deflection_wheel"])
    F = res.forces[0]
    rel = res["body_vel_wheel"] - res["wheel_vel_wheel"]
    scale = np.max(np.abs(F)) * np.max(np.abs(rel))
    assert np.all(F * rel <= 1e-12 * scale)
    on = F != 0
    assert 0.1 < on.mean() < 0.9  # it switched
    np.testing.assert_allclose(F[on], -c * res["body_vel_wheel"][on], rtol=1e-12)

    # independent stepping with the law written out and the plant from cont2discrete
    A, B, Lr = paper_quarter(p)
    Ad, Bd = discrete(A, np.hstack([B, Lr]))
    w = np.diff(zr[0]) / DT
    x = np.zeros(4)
    ref = np.empty((2, w.size))
    for k in range(w.size):
        f = -c * x[QuarterState.BODY_VEL]
        if f * (x[QuarterState.BODY_VEL] - x[QuarterState.WHEEL_VEL]) > 0:
            f = 0.0
        ref[:, k] = x[QuarterState.TIRE_DEFL], f
        x = Ad @ x + Bd @ np.array([f, w[k]])
    assert rel_err(res["tire_deflection_wheel"], ref[0]) < 1e-8
    assert rel_err(F, ref[1]) < 1e-8


def test_semi_active_half_car_is_dissipative_per_corner():
    p = HALF_CARS["iwm"]
    zr = paper_road(2, seconds=3.0, delay_steps=120)
    loop = close_loop(half_car(p), make_law("hybrid", semi_active=True), DT)
    outs = [f"{k}_vel_{c}" for k in ("body", "wheel") for c in ("front", "rear")]
    res = simulate(loop, zr, outs)
    for i, c in enumerate(("front", "rear")):
        rel = res[f"body_vel_{c}"] - res[f"wheel_vel_{c}"]
        F = res.forces[i]
        assert np.all(F * rel <= 1e-12 * np.max(np.abs(F)) * np.max(np.abs(rel)))
        assert np.count_nonzero(F) > 100


# ---------------------------------------------------------------------------------------------
# metrics against the exact steady-state sine response


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")  # ss2tf inside freqresp
@pytest.mark.parametrize("car", ["normal", "iwm"])
@pytest.mark.parametrize("freq", [1.2, 3.0, 7.0])
def test_sine_road_rms_equals_frequency_response(car, freq):
    p = QUARTER_CARS[car]
    a = 0.01
    A, B, Lr = paper_quarter(p)
    w = 2 * np.pi * freq
    C = np.array([
        [0.0, 0.0, 1.0, 0.0],  # tyre deflection
        [1.0, 0.0, 0.0, 0.0],  # suspension deflection
        A[1],  # body acceleration (passive: no force)
    ])
    # road velocity -> output, one SISO system per output; road displacement -> output: x j w
    H = np.array([signal.freqresp(signal.StateSpace(A, Lr, Ci[None, :], [[0.0]]), [w])[1][0]
                  for Ci in C]) * 1j * w
    # cross-check with the resolvent C (jwI - A)^-1 L
    np.testing.assert_allclose(H, (C @ np.linalg.solve(1j * w * np.eye(4) - A, Lr))[:, 0] * 1j * w,
                               rtol=1e-8)
    expected = np.abs(H) * a / np.sqrt(2.0)
    run = run_offline(p, make_law("passive"), SineRoad(amplitude=a, frequency=freq), duration=20.0,
                      dt=DT, settle=10.0)  # body mode decays at ~2 1/s: e^-20 after 10 s
    m = run.metrics
    # the piecewise-linear road between samples attenuates the sine by sinc^2(f dt), 1.6e-4 at
    # 7 Hz; 2e-3 is well inside the 1 % asked for and still catches any factor error
    assert m["tire_deflection_rms"] == pytest.approx(expected[0], rel=2e-3)
    assert m["susp_travel_rms"] == pytest.approx(expected[1], rel=2e-3)
    assert m["body_accel_rms"] == pytest.approx(expected[2], rel=2e-3)
    static = (p.ms + p.mt) * GRAVITY
    assert m["dynamic_tire_load_ratio"] == pytest.approx(p.kt * expected[0] / static, rel=2e-3)


# ---------------------------------------------------------------------------------------------
# the step from the DBC; the values of hil paper and hil sweep checked before anything runs


def test_the_step_is_the_dbc_sensor_cycle_time():
    assert contract_dt() == Contract.load().cycle_time_s("SENS_FRONT") == DT
    p, law = QUARTER_CARS["iwm"], make_law("groundhook", c_grd=3000.0)
    default = run_offline(p, law, PaperRandomRoad(), duration=1.0)
    given = run_offline(p, law, PaperRandomRoad(), duration=1.0, dt=DT)
    assert default.loop.dt == DT and default.metrics == given.metrics


BAD_RUN = [(["--duration", "0"], "duration"), (["--duration", "inf"], "duration"),
           (["--duration", "0.0001"], "shorter than one step"), (["--dt", "0"], "dt must be > 0"),
           (["--dt", "nan"], "dt must be a finite"), (["--speed", "0"], "speed"), (["--speed", "-20"], "speed"),
           (["--speed", "inf"], "speed"), (["--seed", "-1"], "seed"), (["--road", "paper", "--road", "nope"], "road")]
BAD_PAPER = [(["--window", w], "window") for w in ("-1", "0", "nan", "inf")] + [
    (["--c-grd-quarter", "-1"], "c_grd_quarter"), (["--c-grd-half", "nan"], "c_grd_half"),
    (["--c-sky", "inf"], "c_sky"), (["--inertia", "0"], "inertia")]
BAD_SWEEP = [(["--values=-5,1"], "swept gain c_grd must be >= 0"), (["--values=-1:3:3"], ">= 0"),
             (["--values", "nan"], "finite"), (["--values", "1,inf"], "finite"), (["--values", ","], "--values"),
             (["--variant", "x"], "variant")]


@pytest.mark.parametrize("command, argv, expected", [(c, *bad) for c in ("paper", "sweep") for bad in BAD_RUN]
                         + [("paper", *bad) for bad in BAD_PAPER] + [("sweep", *bad) for bad in BAD_SWEEP])
def test_a_bad_value_is_one_error_line_and_nothing_is_simulated(tmp_path, capsys, monkeypatch, command, argv,
                                                               expected):
    def never(*args, **kwargs):
        raise AssertionError("simulated although a value is bad")

    monkeypatch.setattr(paper, "run_offline", never)
    monkeypatch.setattr(sweep, "simulate_batch", never)  # building a loop to size the batch is not simulating
    out = tmp_path / command
    rc = main([command, "--duration", "0.5", "--out", str(out), *argv] + (["--no-progress"] if command == "sweep" else []))
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == "" and not out.exists()
    assert cap.err.startswith("error: ") and cap.err.count("\n") == 1 and expected in cap.err, cap.err


def test_reproduce_writes_the_report_it_returns(tmp_path):
    rep = paper.reproduce(tmp_path, roads=("paper",), duration=0.5, window=0.2)
    assert rep["dt"] == DT and rep["duration"] == 0.5
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(rep["figures"]) and len(rep["figures"]) == 7
    assert (tmp_path / "paper.txt").read_text() == paper.format_table(rep) + "\n"
    assert json.loads((tmp_path / "paper.json").read_text())["claims"] == json.loads(json.dumps(rep["claims"]))
    with pytest.raises(ConfigError, match="roads: expected at least one"):
        paper.PaperSetup(roads=())

