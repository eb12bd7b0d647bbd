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
variance makes that channel's predicted innovation variance match the one seen::

    P <- P + delta_i e_t e_t',    delta_i = (y_i^2 - S_ii) / H_{i,t}^2

so the gain of this one update takes the event into the tyre deflection (where a road step acts at
once). The steady gain puts a 30 m/s^2 wheel step into the tyre deflection too, but also reads it as a
road velocity of 17 m/s, which the next predictions integrate into the tyre deflection (17 mm per
cycle) until the innovations pull it back (a test shows both). Measured first with the strong tracking
form ``P <- lambda P`` on all states: the biases' variance grew at every event and the filter
diverged; on the vehicle and road states only, a bump at 20 m/s went to 3950 % body-velocity error
(a factor of up to 1e4 on velocities and deflections seen by one accelerometer).
After lost readings (a drop, a rejected repeat: ``g`` predictions since the previous update) the
jump may have come in any of the ``g`` steps, and the wheel has answered it since: the added
covariance is ``delta_i sum_j v_j v_j'`` over ``v_j = F^j e_t``, ``j = 0..g-1`` (the jump seen ``j``
steps after it), ``delta_i`` again matching the channel's innovation variance; for ``g = 1`` this is
the form above. With the tyre deflection's jump alone, the wheel's answer over the lost steps was left
in the estimate: a wheel-velocity offset the road velocity then carried (``zu' - r`` is all the
accelerometers see), so body and wheel velocities stayed off together for a second (``hil estimate``
on the bump and the pothole with ``drop30``: 29-152 % body-velocity error, 2.1-11.4 % with the sum;
tests/test_fading.py checks the wheel's velocity on the nominal model).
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
        for i, t in zip(WHEELS, TIRES):
            if not q[i - WHEELS[0]] > self.fade:
                continue
            if self._gap <= 1:
                h = kf.H[i, t]
                if h != 0.0:
                    P[t, t] += (y[i] * y[i] - S[i]) / (h * h)  # a jump of this tyre deflection
                continue
            M = _jumps_since(kf.F, t, self._gap)  # readings were lost: jumps in each step since the last one
            hm = float(kf.H[i] @ M @ kf.H[i])
            if hm > 0.0:
                P += ((y[i] * y[i] - S[i]) / hm) * M
        kf.x = x_prior.reshape(-1, 1).copy()
        kf.P = P
        kf.update(z)
        self._fresh = False
        self._calm = self._pcalm = 0
        if not self._replaying:  # a late set's replay makes the same step again: counted once
            self.fades += 1
        return True


def _jumps_since(F: np.ndarray, t: int, gap: int) -> np.ndarray:
    """``sum_j v_j v_j'`` over the ``gap`` steps since the latest update, ``v_j = F^j e_t``: a jump of
    the tyre deflection ``t`` in each of them, as the current state sees it (``j`` steps after it)."""
    v = np.zeros(F.shape[0])
    v[t] = 1.0
    M = np.outer(v, v)
    for _ in range(gap - 1):
        v = F @ v
        M += np.outer(v, v)
    return M
