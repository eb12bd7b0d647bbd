"""ecu.road_models: the closed-form road models against the plant's road spectra, their
discretisation against the scalar closed form and the estimator's own matrices, and ``hil
estimate``'s variants that use them (a per-case matched model, the ride height)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm

from hil_suspension.dbc.values import ConfigError
from hil_suspension.ecu.estimator import ROAD_STD, ROAD_TAU, Estimator
from hil_suspension.ecu.nominal import N_BIAS, N_VEHICLE
from hil_suspension.ecu.road_models import (RoadModel, iso_displacement, iso_velocity, paper_displacement,
                                            road_blocks, scalar_q, select_road_model)
from hil_suspension.ecu.sensor_model import van_loan
from hil_suspension.plant.road import make_road
from hil_suspension.plant.road.iso import ISO_GD_N0, ISO_N0, IsoRoad
from hil_suspension.sim.estimation import (AFTER, Case, EstimationError, Settings, make_estimator,
                                           matched_road_model, run_case)

ROAD = slice(N_VEHICLE + N_BIAS, N_VEHICLE + N_BIAS + 2)


@pytest.mark.parametrize("road_class, speed", [("A", 10.0), ("C", 20.0), ("D", 30.0)])
def test_iso_displacement_matches_the_velocity_intensity_and_the_variance(road_class, speed):
    road = IsoRoad(road_class=road_class, speed=speed)
    m = iso_displacement(road.gd_n0, speed, road.n_min, road.n_max)
    assert m.std ** 2 == pytest.approx(road.variance(), rel=1e-12)
    # the white velocity: 2 qc = (2 pi n0)^2 Gd v, and the height PSD well above 1/(2 pi tau) is the road's
    assert 2 * m.qc == pytest.approx((2 * math.pi * ISO_N0) ** 2 * road.gd_n0 * speed, rel=1e-12)
    f = 20.0
    assert m.height_psd(f) == pytest.approx(float(road.psd(f)), rel=2e-3)
    assert m.tau == pytest.approx(1 / (math.pi ** 2 * road.n_min * speed), rel=0.01)


def test_iso_velocity_has_the_road_velocity_below_the_band_edge():
    road = IsoRoad(road_class="C", speed=20.0)
    m = iso_velocity(road.gd_n0, 20.0, road.n_max)
    assert m.kind == "velocity" and m.tau == pytest.approx(1 / (2 * math.pi * road.n_max * 20.0))
    f = 1.0  # far below the edge (57 Hz): velocity PSD (2 pi f)^2 G(f) is the road's
    assert (2 * math.pi * f) ** 2 * m.height_psd(f) == pytest.approx((2 * math.pi * f) ** 2 * float(road.psd(f)),
                                                                     rel=1e-3)


def test_paper_displacement_matches_the_body_band_and_the_mean_velocity():
    std, hold = 0.01, 0.05
    m = paper_displacement(std, hold)
    assert m.height_psd(0.0) == pytest.approx(2 * std ** 2 * hold, rel=1e-12)  # the held road's PSD at DC
    # the held road's velocity PSD 8 std^2 sin^2(pi f T) / T averaged over 0..500 Hz (the filter's band)
    mean, _ = quad(lambda f: 8 * std ** 2 * math.sin(math.pi * f * hold) ** 2 / hold, 0, 500, limit=400)
    assert 2 * m.qc == pytest.approx(mean / 500, rel=1e-3)
    assert (m.std, m.tau) == pytest.approx((0.008409, 0.035355), rel=1e-4)


@pytest.mark.parametrize("kind", ["displacement", "velocity"])
def test_the_road_block_discretises_to_the_scalar_closed_form(kind):
    model = RoadModel(0.02, 0.3, kind)
    G = np.array([[-1.0, 0.0], [0.0, -1.0]])  # a tyre deflection per wheel, t' = -zr'
    A_rr, A_vr, Gv, Gr = road_blocks(model, G)
    A = np.zeros((4, 4))
    A[:2, 2:], A[2:, 2:] = A_vr, A_rr
    Gw = np.vstack([Gv, Gr])
    dt = 0.001
    F, Q = van_loan(A, model.qc * Gw @ Gw.T, dt)
    phi, q = scalar_q(model, dt)
    assert np.allclose(F, expm(A * dt), rtol=0, atol=1e-14)
    assert F[2, 2] == pytest.approx(phi, rel=1e-12) and Q[2, 2] == pytest.approx(q, rel=1e-9)
    # the whole block against the integral of e^{As} Qc e^{A's} by Simpson's rule on 200 intervals
    Qc = model.qc * Gw @ Gw.T
    n = 200
    step, E = expm(A * dt / n), np.eye(4)
    terms = []
    for _ in range(n + 1):
        terms.append(E @ Qc @ E.T)
        E = step @ E
    w = np.ones(n + 1)
    w[1:-1:2], w[2:-1:2] = 4, 2
    ref = np.tensordot(w, np.array(terms), axes=1) * dt / (3 * n)
    assert np.allclose(Q, ref, rtol=1e-9, atol=1e-16 * np.abs(Q).max())


def test_the_estimator_builds_the_road_model_it_is_given():
    """The legacy displacement model (road_std, road_tau) against the matrices built by hand, as the
    estimator built them before it took a RoadModel; a velocity model's road state enters as zr' = r."""
    from hil_suspension.ecu.nominal import Calibration, nominal_model

    est = Estimator(dt=0.001, road_std=ROAD_STD, road_tau=ROAD_TAU, adapt=None)
    m, n = nominal_model(Calibration()), 14
    A = np.zeros((n, n))
    A[:N_VEHICLE, :N_VEHICLE] = m.A
    A[ROAD, ROAD] = -np.eye(2) / ROAD_TAU
    A[:N_VEHICLE, ROAD] = -m.G / ROAD_TAU
    Gw = np.zeros((n, 2))
    Gw[:N_VEHICLE], Gw[ROAD] = m.G, np.eye(2)
    F, Q_road = van_loan(A, 2 * ROAD_STD ** 2 / ROAD_TAU * Gw @ Gw.T, 0.001)
    assert np.allclose(est.kf.F, F, rtol=0, atol=1e-15)
    assert np.allclose(est._Q_parts["road"], Q_road, rtol=1e-12, atol=1e-20)
    assert est.kf.P[ROAD, ROAD] == pytest.approx(np.eye(2) * ROAD_STD ** 2)
    vel = Estimator(dt=0.001, road_model={"std": 0.4, "tau": 0.003, "kind": "velocity"}, adapt=None)
    A[ROAD, ROAD], A[:N_VEHICLE, ROAD] = -np.eye(2) / 0.003, m.G
    assert np.allclose(vel.kf.F, expm(A * 0.001), rtol=0, atol=1e-14)
    assert vel.kf.P[ROAD, ROAD] == pytest.approx(np.eye(2) * 0.16)


def test_the_after_configurations_road_model_is_iso_c_at_20_m_s_as_a_velocity():
    d = make_estimator(AFTER, 0.001).road_model
    ref = iso_velocity(ISO_GD_N0["C"], 20.0)
    assert d.kind == "velocity" and (d.std, d.tau) == pytest.approx((ref.std, ref.tau), rel=1e-12)
    assert (d.std, d.tau) == pytest.approx((0.4239, 0.002812), rel=1e-3)
    assert Estimator(dt=0.001).road_model == RoadModel(ROAD_STD, ROAD_TAU, "displacement")  # the default
    assert select_road_model(None, 0.02) == RoadModel(0.02, ROAD_TAU, "displacement")
    with pytest.raises(ConfigError, match="give one of them"):
        select_road_model({"std": 0.1, "tau": 0.01}, 0.02)


def test_matched_model_per_road():
    assert matched_road_model(make_road("iso:C", speed=20.0)) == pytest.approx(
        {"std": iso_displacement(ISO_GD_N0["C"], 20.0).std, "tau": iso_displacement(ISO_GD_N0["C"], 20.0).tau,
         "kind": "displacement"})
    assert matched_road_model(make_road("paper"))["tau"] == pytest.approx(0.05 / math.sqrt(2))
    assert matched_road_model(make_road("bump")) is None


def test_bad_road_models_are_one_clear_error():
    with pytest.raises(ConfigError, match="kind must be one of"):
        RoadModel(0.01, 0.1, "held")
    with pytest.raises(EstimationError, match="its fields are"):
        make_estimator({"road_model": {"std": 0.01, "tau": 0.1, "shape": 2}}, 0.001)
    with pytest.raises(EstimationError, match="expected a RoadModel or an object"):
        make_estimator({"road_model": 0.5}, 0.001)
    assert RoadModel.of(None, 0.01, 0.1) == RoadModel(0.01, 0.1) and RoadModel.of({"std": 1, "tau": 2}, 0, 0).tau == 2


def test_the_ride_height_tightens_the_body_velocity():
    s = Settings(duration=1.0, settle=0.5)
    rows = [run_case(Case("iso:C", 20.0, "passive", variant=v, settings=kw), s)
            for v, kw in (("acc", {"road_model": "matched"}), ("h", {"road_model": "matched", "height": True}))]
    acc, h = rows
    assert acc["height_every"] == 0 and h["height_every"] == 10
    assert h["body_pred_mm_s"][0] < 0.9 * acc["body_pred_mm_s"][0]
    assert h["body_err_abs_mm_s"][0] < acc["body_err_abs_mm_s"][0]
