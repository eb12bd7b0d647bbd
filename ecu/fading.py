"""An innovation-driven fading step for road events the learnt road model cannot explain.

The learnt road intensity (:mod:`ecu.adaptive`) follows a road's class over windows of about a
second; a single event (a bump, a pothole, a held step of the paper road) is over within one. With
the velocity road model a 14 mm height step in one cycle is a road velocity of 14 m/s, tens of
standard deviations of the model's: the wheel channel's innovation is huge for several cycles while
the filter's small gain walks the state toward it (NIS above the ECU's plausibility limit, body
velocity errors of 15-34 % over a bump's window, issue 14).

The event step (a one-step jump of the tyre deflection, the "rough-road" mode of a two-model filter
taken for one update; a strong tracking / fading idea: Zhou & Frank 1996, "Strong tracking filtering
of nonlinear time-varying stochastic systems with coloured noise", Int. J. Control 65(2); the
adaptive fading Kalman filter of Kim, Jee & Lee 2006, "Adaptive fading Kalman filter with an
application", Automatica 42(1)): when a wheel channel's ``q_i = y_i^2 / S_ii`` exceeds ``fade``
(the ECU's 100: a 10-sigma innovation, p = 1.5e-23 for a consistent filter), the update of this cycle is made again
from the prior ``(x, P)`` with a jump of that wheel's tyre deflection ``t_i`` added to it, whose
variance makes that channel's predicted innovation variance match the one seen. The road steps at an
unknown time within the step, or within any of the ``g`` steps since the previous update when readings
were lost (a drop, a rejected repeat: ``g`` predictions since it), and the wheel has answered it since::

    P <- P + delta_i M,   M = sum_{j=0}^{g-1} v_j v_j',   v_j = F^(j + 1/2) e_t,
    delta_i = (y_i^2 - S_ii) / (H_i M H_i')

(the jump at the middle of each step, as the current state sees it; ``F^(1/2)`` the principal root of
the transition). So the gain of this one update takes the event into the tyre deflection and the
wheel's answer to it. The steady gain puts a 30 m/s^2 wheel step into the tyre deflection too, but
also reads it as a road velocity of 17 m/s, which the next predictions integrate into the tyre
deflection (17 mm per cycle) until the innovations pull it back (a test shows both).

Measured before this form (issue 14's ``hil estimate``, 30 s, the ECU's configuration):

* the jump at the sampling instant (``v = e_t``) and after lost readings too: the wheel's answer
  over the lost steps stayed in the estimate, a wheel-velocity offset the road velocity then carried
  (``zu' - r`` is all the accelerometers see), so body and wheel velocities stayed off together for
  a second: 29-152 % body-velocity error on the bump and the pothole with ``drop30``;
  ``F^j e_t`` over the lost steps: 0.9-11.4 % (tests/test_fading.py checks the wheel's velocity
  on the nominal model);
* the paper road's held steps with the jump at the instant: body channels' NIS 1.10 (the body felt
  the wheel's answer within the step, which the model did not have), 0.99-1.00 at mid-step.

Measured first with the strong tracking
form ``P <- lambda P`` on all states: the biases' variance grew at every event and the filter
diverged; on the vehicle and road states only, a bump at 20 m/s went to 3950 % body-velocity error
(a factor of up to 1e4 on velocities and deflections seen by one accelerometer).
The NIS kept is the first one (the statistic of the filter as it was). The filter then runs its full
recursion (the steady path leaves at the event and comes back once the gain has settled again, as
after a start). Deterministic: it depends on the state and the measurement only.
"""

from __future__ import annotations

import numpy as np

from .nominal import EstState

#: the wheel channels of the measurement vector ``[body_f, body_r, wheel_f, wheel_r]``
WHEELS = (2, 3)
#: the tyre deflections the wheel channels see at once (:class:`~ecu.nominal.EstState`)
TIRES = (EstState.TIRE_DEFL_F, EstState.TIRE_DEFL_R)


class Fading:
    """The fading step (a mixin of :class:`~ecu.estimator.Estimator`): :meth:`_fade` after an update."""

    def _fade(self, y: np.ndarray, inv_s: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray | None,
              z: np.ndarray) -> bool:
        """Redo this cycle's accelerometer update with the faded prior when a wheel channel's ``q``
        is above ``fade``; ``P_prior`` None: the steady state's (the filter leaves it). True if it did."""
        q = y[2] * y[2] * inv_s[2], y[3] * y[3] * inv_s[3]
        if not max(q) > self.fade:
            return False
        kf = self.kf
        if P_prior is None:  # from the steady path: its covariance before this update, and the full recursion
            self._cyc_acc -= 1
            self._leave_steady()
            self._cyc_acc += 1
            P_prior = kf.P
        P = P_prior.copy()
        S = 1.0 / inv_s
        F = kf.F
        if self._half_of is not F:  # F^(1/2): the transition over half a step (the model's, so once per model)
            self._half_of, self._half = F, _half_step(F)
        for i, t in zip(WHEELS, TIRES):
            if q[i - WHEELS[0]] > self.fade:
                M = _jumps_since(F, self._half, t, max(1, self._gap))
                hm = float(kf.H[i] @ M @ kf.H[i])
                if hm > 0.0:
                    P += ((y[i] * y[i] - S[i]) / hm) * M  # jumps of this tyre deflection
        kf.x = x_prior.reshape(-1, 1).copy()
        kf.P = P
        kf.update(z)
        self._fresh = False
        self._calm = self._pcalm = 0
        if not self._replaying:  # a late set's replay makes the same step again: counted once
            self.fades += 1
        return True


def _half_step(F: np.ndarray) -> np.ndarray:
    """``F^(1/2)``, the principal square root (``expm(A dt / 2)`` for ``F = expm(A dt)``)."""
    from scipy.linalg import sqrtm  # scipy.linalg: loaded with the filter's DARE anyway

    return np.real(sqrtm(F))


def _jumps_since(F: np.ndarray, half: np.ndarray, t: int, gap: int) -> np.ndarray:
    """``sum_j v_j v_j'`` over the ``gap`` steps since the latest update, ``v_j = F^(j + 1/2) e_t``: a
    jump of the tyre deflection ``t`` within each of them (at its middle), as the current state sees it."""
    v = half[:, t].copy()
    M = np.outer(v, v)
    for _ in range(gap - 1):
        v = F @ v
        M += np.outer(v, v)
    return M
