"""The event step (ecu/fading.py): an update whose wheel innovation is far outside its predicted spread
is made again with a jump of that tyre deflection; on a bump the learnt velocity road model then
follows the event instead of walking toward it."""

from __future__ import annotations

import numpy as np
import pytest

from hil_suspension.ecu.config import AFTER_ECU, EcuConfig
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.nominal import EstState
from hil_suspension.sim import estimation

DT = 1e-3


def _steady(fade: float | None) -> Estimator:
    est = Estimator(dt=DT, **{**EcuConfig(**AFTER_ECU).estimator_options(), "fade": fade, "adapt": None})
    est.kf.P = est._gains(10).P_prior[0].copy()  # from the periodic limit: steady within 400 cycles
    for k in range(400):
        est.update(np.zeros(4), np.zeros(2))
        if k % 10 == 0:
            est.update_height(np.zeros(2))
        est.predict(np.zeros(2))
    assert est.steady
    return est


def test_a_wheel_innovation_far_outside_its_spread_moves_the_tyre_deflection_at_once():
    plain, faded = _steady(None), _steady(100.0)
    z = np.array([0.0, 0.0, 30.0, 0.0])  # a road step under the front wheel: 30 m/s^2 on its accelerometer
    nis_plain, nis_faded = plain.update(z, np.zeros(2)), faded.update(z, np.zeros(2))
    assert nis_faded == nis_plain > 1000  # the NIS kept is the filter's as it was
    assert faded.fades == 1 and plain.fades == 0 and not faded.steady  # the full recursion after an event
    t, r = EstState.TIRE_DEFL_F, EstState.ROAD_F
    H = faded.kf.H
    resid_plain, resid_faded = (z - H @ plain.x)[2], (z - H @ faded.x)[2]
    assert abs(resid_faded) < 1e-4 * 30.0 and abs(resid_plain) > 100 * abs(resid_faded)
    # both put the step into the tyre deflection; the plain gain also reads it as a road velocity of
    # 17 m/s (t' = zu' - r moves t by 17 mm per cycle after it), the faded one does not
    assert faded.x[t] == pytest.approx(plain.x[t], rel=0.05)
    assert abs(plain.x[r]) > 10.0 and abs(faded.x[r]) < 0.01
    assert abs(faded.x[EstState.TIRE_DEFL_R]) < 1e-3 * abs(faded.x[t])  # the rear wheel's stays
    assert faded.consistency()["fading"] == {"limit": 100.0, "updates": 1}  # the limit given (not the ECU's)


def test_an_innovation_inside_the_limit_changes_nothing():
    plain, faded = _steady(None), _steady(100.0)
    z = np.array([0.01, -0.01, 0.05, -0.05])
    assert faded.update(z, np.zeros(2)) == plain.update(z, np.zeros(2))
    np.testing.assert_array_equal(faded.x, plain.x)
    assert faded.fades == 0 and faded.steady


def test_on_a_bump_the_event_step_keeps_the_body_velocity_error_within_the_target():
    # the ECU's defaults (the event step on), the bump at 5 s (the road scale learnt down on the flat road
    # before it: 41 % front body-velocity error without the step at a 2 s settle, 22 % with it)
    case = estimation.Case("bump", 20.0, "skyhook", variant="after", settings=estimation.AFTER)
    row = estimation.run_case(case, estimation.Settings(duration=7.5, settle=5.0))
    print("body velocity error over the bump's window, %:", row["body_err_pct"])
    assert row["error_pass"] and max(row["body_err_pct"]) <= 10.0


@pytest.mark.parametrize("lost, jump", [(1, 0.01), (3, 0.03)])
def test_a_jump_during_lost_readings_is_placed_in_the_steps_it_spans(lost, jump):
    # the nominal model itself as the truth: the front tyre deflection jumps (m) while `lost` readings
    # are lost, so the wheel has answered it for `lost` steps when the next reading comes; a jump of the
    # tyre deflection alone (the no-gap step) leaves that answer, the wheel's velocity, as an error
    spans, single = _steady(100.0), _steady(100.0)
    x = spans.x.copy()
    x[EstState.TIRE_DEFL_F] -= jump
    for _ in range(lost):
        x = spans.kf.F @ x
    for est in (spans, single):
        for _ in range(lost):
            est.predict(np.zeros(2))
    z = spans.kf.H @ x
    assert spans._predicted == single._predicted == 1 + lost
    single._predicted = 1  # the no-gap form, for comparison: as if nothing had been lost
    single.update(z, np.zeros(2))
    spans.update(z, np.zeros(2))
    assert spans.fades == single.fades == 1 and spans._gap == 1 + lost and single._gap == 1
    w = EstState.WHEEL_VEL_F
    err_spans, err_single = abs(spans.x[w] - x[w]), abs(single.x[w] - x[w])
    print(f"wheel velocity error after {lost} lost: {1e3 * err_spans:.2f} mm/s, tyre jump alone "
          f"{1e3 * err_single:.2f} mm/s (truth {1e3 * x[w]:.1f} mm/s)")
    assert err_single > 0.3 * abs(x[w])
    assert err_spans < 0.5 * err_single
