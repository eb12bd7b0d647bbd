"""State estimation from the accelerometers: a filterpy Kalman filter on the nominal model.

State ``x = [s_f, s_r, t_f, t_r, z', theta', zu_f', zu_r', b_bf, b_br, b_wf, b_wr, r_f, r_r]``
(layout :class:`~ecu.nominal.EstState`): the half car's relative deflections and
absolute velocities (observable through the tyre springs, see
``tests/test_estimator.py`` for the rank test), one bias per accelerometer
(random walk), so a 5-50 mg bias is estimated instead of integrating into a
velocity offset, and the road height under each wheel.

The road is the unknown input, one first-order state per wheel (:mod:`ecu.road_models`): by default
of this class the road height as first-order Gauss-Markov (10 mm, 25 ms; ``road_std``/``road_tau``); the
ECU's default (:class:`~ecu.config.EcuConfig`, issue 14's "after" configuration,
:data:`~hil_suspension.sim.estimation.AFTER`) takes the road *velocity* as the
state (``zr' = r``, ``r' = -r/tau + w``), started at ISO 8608 class C at 20 m/s (0.424 m/s, 2.81 ms,
:data:`~ecu.road_models.VELOCITY_START`), learnt online, with the ride height, and falls back to
the height model when no ride height comes within ``height_timeout`` (:mod:`ecu.model_switch`).
The matrices: :mod:`ecu.process`. Discrete model at the control step ``dt`` (exact ZOH, Van Loan for ``Q``)::

    x_{k+1} = F x_k + B u_k + w_k,       Q = E[w w']  (road + model error + bias walk)
    z_k     = H x_k + D u_{k-1} + v_k,    R = E[v v']  (sensor noise + quantisation)

The accelerometers sampled at ``t_k`` see the force held over the previous step,
``u_{k-1}``; the filter removes that known feed-through before its update. The ride height's ``R``
is the datasheet's noise plus ``lsb^2/12`` (:meth:`~ecu.sensor_model.SensorNoise.height_variances`).

Road model learnt online (:mod:`ecu.adaptive`, covariance matching, Mehra 1970 / Myers & Tapley
1976), opt-in here (``adapt=None``, this class's default: the configured model stays fixed; the ECU's
default adapts): the intensities of the road
process (from the wheel channels' NIS) and of the body's model error (from the body channels') are
rescaled every ``adapt.every`` updates while their NIS ratio is outside ``1 +- adapt.band``; ``Q`` is
linear in the two, so a new model costs one DARE, computed in steps over the next cycles
(:mod:`ecu.riccati`, :mod:`ecu.model_switch`: tens of us in any cycle). The correlation time stays
fixed: a 15 s sweep of
1.4-11.2 ms (issue 14) moved the body-velocity error by less than the front/rear spread of one run,
and the wheel innovations' autocorrelation (0.05-0.7 at lags 1-10 ms at every ``tau``) is set by
the road's band limit, not by ``tau``, so neither tells it.

Steady state: the filter starts with the full (time-varying) recursion of filterpy's
``KalmanFilter``; once its gain is within ``steady_tol`` of its limit for ``steady_cycles`` updates
it switches to the steady path, which keeps the ECU cycle short: one fused step per update
(innovation, ``S^-1 y``, corrected state and the quantities of :meth:`Estimator.corner_estimate` as
one ``np.dot`` into preallocated arrays) and one per prediction (``[F B] [x; u]``), no filterpy
call; :mod:`ecu.steady` is that cycle on Python floats, for the ECU's steady fast path.
With the accelerometers alone the limit is the DARE's gain (the path equals filterpy's
``update_steadystate`` / ``predict_steadystate``, a test checks it to 1e-12). With the ride height
every ``M``-th cycle (after that cycle's accelerometer update) the limit is periodic
(:mod:`ecu.periodic`: one accelerometer gain per phase and the height's, from the lifted DARE of
one period): the filter switches once the pattern has held and every phase's gain has been near
its limit for ``steady_cycles`` updates, and leaves (back to the full recursion from the periodic
covariance of that point of the cycle) at a drop, a missing or an extra update. Late
measurements: :meth:`Estimator.update_late` (:mod:`ecu.late`). When the adaptation changes the road
model in the steady state, the steady gains are recomputed (in steps; the previous ones serve until
then) and the steady path goes on with them; before the switch, the new model becomes the
time-varying filter's ``Q`` at once and the switch's target once computed. A new height pattern's
periodic gains come in steps too.

Road events (``fade``, opt-in here, on in the ECU's default): an update whose wheel innovation is far
outside its predicted spread is made again with a jump of that tyre deflection (:mod:`ecu.fading`).

Consistency: each update's normalised innovation squared ``y' S^-1 y`` is kept (its mean against the
chi-square bounds ``chi2.ppf([a/2, 1-a/2], N m) / N``, ``m`` = 4), and per channel ``q_i = y_i^2 / S_ii``
with its mean, excess kurtosis and median, in bounded memory (:mod:`ecu.consistency`,
:class:`ChannelNis`); :func:`verdict` words the ratio.

Divergence: :meth:`Estimator.finite` says whether the state is still a number
(:class:`~ecu.core.EcuCore` checks it, and the NIS, every cycle); :meth:`Estimator.reset`
restarts the filter from its prior (the initial state and covariance, the full
recursion again until the gain is steady), as at power-up, so a diverged filter can come back.
Non-finite NIS values are left out of :meth:`Estimator.consistency` and counted.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from hil_suspension.dbc import Contract
from hil_suspension.dbc.values import ConfigError, check_int, check_number

from .adaptive import AdaptConfig, RoadAdapter
from .consistency import (_Q_BLOCK, CHANNELS, CHI2_1_MEDIAN, KURTOSIS_LIMIT, ChannelNis, kurtosis_limit,
                          nis_consistency, verdict)
from .fading import Fading
from .late import LateMeasurements
from .laws import CornerEstimate
from .model_switch import ModelSwitch
from .nominal import N_STATES, N_VEHICLE, Calibration
from .periodic import PeriodicGains, dare_gain, fused_update
from .process import build_process
from .road_models import ROAD_STD, ROAD_TAU, RoadModel, select_road_model
from .sensor_model import SensorNoise, van_loan
from .steady import SteadyCycle, propagate as _propagate

# filterpy and scipy are imported where the filter is built (a cheap ``--help``)
__all__ = ["CHANNELS", "CHI2_1_MEDIAN", "KURTOSIS_LIMIT", "QUANTITIES", "ROAD_STD", "ROAD_TAU", "AdaptConfig",
           "ChannelNis", "Estimator", "SensorNoise", "kurtosis_limit", "van_loan", "verdict"]

#: the quantities the plant's truth frames carry, as the estimator gives them (:meth:`Estimator.corner_estimate`
#: computes all of them, :attr:`Estimator.last_quantities`; :meth:`Estimator.quantity_covariance`)
QUANTITIES = ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear",
              "tire_deflection_front", "tire_deflection_rear", "susp_deflection_front", "susp_deflection_rear")

#: the white model error's intensity on the body's and wheels' accelerations, (m/s^2)^2/Hz (issue 14's
#: "after" configuration uses 1e-7: with the learnt velocity road model 1e-6 gives the paper road
#: 11.0 % body-velocity error with sky-hook, 1e-7 4.9 %; 1e-8 makes ISO D at 10 m/s inconsistent, NEES/8 2.5)
ACCEL_MODEL_PSD = 1e-6


class Estimator(ModelSwitch, Fading, LateMeasurements, SteadyCycle):
    """Kalman filter of the half car from four accelerometers (and optional ride height).

    Call :meth:`update` with the accelerations sampled at ``t_k`` (or skip it when
    no valid frame came), read :meth:`corner_estimate`, then :meth:`predict` with
    the force commanded for the step. ``road_model``: the road state's model
    (:class:`~ecu.road_models.RoadModel` or its fields; ``None``: the default, or the displacement
    model of ``road_std``/``road_tau`` when one is given). ``adapt``: how the road model is learnt
    (:class:`~ecu.adaptive.AdaptConfig`; ``None``, the default: the model stays fixed). ``max_lag``: the oldest late measurement
    :meth:`update_late` applies, in cycles (0: none; keeps no history). ``height_timeout`` (s; ``None``:
    never): with the velocity road model, the fall-back to the height model when no ride height came
    for that long (:mod:`ecu.model_switch`, :attr:`fallback`). ``fade`` (``None``: off): the wheel
    channels' ``q`` above which an update is made again with a faded prior (:mod:`ecu.fading`).
    """

    def __init__(
        self,
        cal: Calibration | None = None,
        dt: float | None = None,
        noise: SensorNoise | None = None,
        road_model: RoadModel | dict | None = None,
        road_std: float | None = None,
        road_tau: float | None = None,
        accel_model_psd: float = ACCEL_MODEL_PSD,
        steady_tol: float | None = 0.1,
        steady_cycles: int = 100,
        adapt: AdaptConfig | dict | None = None,
        max_lag: int = 8,
        height_timeout: float | None = None,
        fade: float | None = None,
    ) -> None:
        from .kalman import KalmanFilter  # filterpy's, without scipy.stats at import (ecu.kalman)

        self.cal = cal or Calibration()
        if dt is None:  # the packaged DBC's sensor cycle time
            dt = Contract.load().cycle_time_s("SENS_FRONT")
        self.dt = dt = check_number(dt, "estimator dt", unit="s", positive=True)
        self.road_model = road = select_road_model(road_model, road_std, road_tau)
        check_number(accel_model_psd, "accel_model_psd", nonnegative=True)
        self.noise = noise or SensorNoise()
        proc = build_process(self.cal, dt, self.noise, road, accel_model_psd)
        m, n, F, Bd, H = proc.model, N_STATES, proc.F, proc.B, proc.H
        self._Q_parts = proc.Q_parts
        kf = KalmanFilter(dim_x=n, dim_z=4, dim_u=2)
        kf.F, kf.B, kf.Q, kf.H = F, Bd, proc.Q(), H
        kf.R = np.diag(self.noise.variances(dt))
        kf.P = proc.P0.copy()
        self.kf = kf
        self._x0, self._P0 = kf.x.copy(), kf.P.copy()  # the prior, for reset()
        self.resets = 0
        self.model = m
        self._D = m.D_acc
        self._H_defl = np.hstack([m.C_defl, np.zeros((2, N_STATES - N_VEHICLE))])
        self._R_defl = np.diag(self.noise.height_variances())  # the datasheet's noise + lsb^2/12
        self._corner_rows = np.vstack([
            np.hstack([m.C_body_vel, np.zeros((2, N_STATES - N_VEHICLE))]),
            np.hstack([m.C_wheel_vel, np.zeros((2, N_STATES - N_VEHICLE))]),
            np.hstack([m.C_tire, np.zeros((2, N_STATES - N_VEHICLE))]),
            np.hstack([m.C_defl, np.zeros((2, N_STATES - N_VEHICLE))]),
        ])  # rows in the order of QUANTITIES
        self.last_quantities = np.zeros(len(QUANTITIES))
        self._last_tire: tuple[float, float] | None = None
        self.last_corner = CornerEstimate(np.zeros(2), np.zeros(2), np.zeros(2))
        self._u = np.zeros((2, 1))
        self._z = np.zeros((4, 1))
        self.nis: list[float] = []
        # the fused steady path's arrays: buf = [accel(4), u_prev(2), x(14), u(2)]; an update is
        # out = M buf[:20] = [y(4), S^-1 y(4), x+(14), quantities(8)], a prediction x <- [F B] buf[6:22]
        self._buf = np.zeros(4 + 2 + n + 2)
        self._out = np.zeros(4 + 4 + n + len(QUANTITIES))
        self._xnext = np.zeros(n)
        self._FB = np.hstack([F, Bd])
        self._views()
        self._M = np.zeros((len(self._out), 4 + 2 + n))
        self._fresh = False  # _out's quantities are those of the current x (an update, nothing since)
        self._hbuf = np.zeros(2 + n)  # the fused height update: [height(2), x(14)] -> [x+(14), quantities(8)]
        self._hout = np.zeros(n + len(QUANTITIES))
        # steady-state switch: the limit gain from the discrete Riccati equation; once
        # the time-varying gain is within ``steady_tol`` (relative) of it for
        # ``steady_cycles`` updates in a row, the filter takes that gain and runs the fused steady path
        self.steady_tol = steady_tol
        self.steady_cycles = steady_cycles
        self._steady = False
        self.steady_at: int | None = None
        self._calm = 0
        self.updates = 0
        self._predicted = 0  # predictions since the latest update (quantity_covariance)
        self._gap = 1  # predictions between the latest update and the one before it (ecu.fading)
        # the road model learnt online (module docstring); its windows come from the NIS blocks' folds
        if isinstance(adapt, dict):
            try:
                adapt = AdaptConfig(**adapt)
            except TypeError:
                fields = list(AdaptConfig.__dataclass_fields__)
                raise ConfigError(f"adapt: its fields are {fields}, got {sorted(adapt)}") from None
        elif adapt is not None and not isinstance(adapt, AdaptConfig):
            raise ConfigError(f"adapt must be an AdaptConfig, its fields as a dict, or None, got {adapt!r}")
        self.adapter = None if adapt is None else RoadAdapter(adapt)
        block = _Q_BLOCK if adapt is None else min(_Q_BLOCK, adapt.first, adapt.block if adapt.attack else _Q_BLOCK)
        self.channels = ChannelNis(CHANNELS, block=block)
        if self.adapter is not None:
            self.channels.on_fold = self.adapter.add
        # the periodic steady state with the ride height (module docstring): the gains per period of
        # the current Q, the one in use while steady (None: the accelerometers' steady state), and the
        # pattern seen: updates in the current cycle, cycles since the latest height cycle, the gap
        # between the latest two, accelerometer updates in a row within steady_tol of the periodic gain
        self._periodic: dict[int, PeriodicGains | None] = {}
        self._sched: PeriodicGains | None = None
        self._sphase = 0
        self._cyc_acc = self._cyc_h = self._pcalm = self._repeats = 0  # _repeats: gaps in a row equal to _period
        self._hphase: int | None = None
        self._period: int | None = None
        self._Mcur, self._inv_s_cur = self._M, None  # the fused update of the current phase
        self._init_switch(None if height_timeout is None else check_number(height_timeout, "height_timeout",
                                                                             unit="s", positive=True))
        self._set_gain()  # sets _inv_s_cur
        self.fade = None if fade is None else check_number(fade, "fade", positive=True)
        self.fades = 0  # updates made again with a faded prior (ecu.fading)
        self._half_of = self._half = None  # the transition F^(1/2) of the event step, for this F (ecu.fading)
        self.gain_recomputations = 0  # steady gains recomputed after the road model changed
        # late measurements: per cycle (the latest max_lag and the current one) what a roll-back needs
        self.max_lag = check_int(max_lag, "max_lag", low=0)
        self.late_applied = self.late_rejected = 0
        self._history: deque[list] = deque(maxlen=self.max_lag + 1)
        self._open_cycle()

    def _set_gain(self, dare: tuple | None = None) -> None:
        """The DARE gain of the current ``Q`` (``dare``: computed already, :mod:`ecu.model_switch`),
        ``1 / diag(S)`` and the fused step's matrix."""
        kf = self.kf
        self._K_ss, self._P_ss, self._SI_ss = dare or dare_gain(kf.F, kf.H, kf.Q, kf.R)
        # per-channel NIS q_i = y_i^2 / S_ii (module docstring), with 1 / diag(S) of the steady state
        self._inv_s_ss = None if self._SI_ss is None else 1.0 / np.diag(np.linalg.inv(self._SI_ss))
        self._periodic.clear()  # of the previous Q
        if self._sched is None:
            self._inv_s_cur = self._inv_s_ss
        if self._K_ss is not None:  # in place: the steady path holds this array
            self._K_ss_scale = float(np.abs(self._K_ss).max())
            self._M[:] = fused_update(self._K_ss, self._SI_ss, kf.H, self._D, self._corner_rows)

    @property
    def steady(self) -> bool:
        """Whether the steady gain and the fused path are in use (set True: switch to them now)."""
        return self._steady

    @steady.setter
    def steady(self, value: bool) -> None:
        if value and not self._steady:
            self._enter_steady(None)
        elif not value and self._steady:
            self._leave_steady()

    def _enter_steady(self, gains: PeriodicGains | None, phase: int = 0) -> None:
        """To the fused path: the accelerometers' steady state (``gains`` None) or the periodic one at
        the start of cycle ``phase``."""
        kf = self.kf
        self._buf[6:6 + N_STATES] = kf.x[:, 0]
        kf.x = self._buf[6:6 + N_STATES].reshape(N_STATES, 1)  # a view: kf.x is the fused path's x
        kf.y = self._out[0:4].reshape(4, 1)
        self._sched = gains
        if gains is None:
            kf.K, kf.P, kf.SI = self._K_ss.copy(), self._P_ss.copy(), self._SI_ss.copy()
            self._Mcur, self._inv_s_cur = self._M, self._inv_s_ss
        else:
            self._set_phase(phase)
            kf.P = gains.P_prior[phase].copy()
        self._steady = True
        self._fresh = False

    def _set_phase(self, phase: int) -> None:  # the periodic steady state's fused update for ``phase``
        g = self._sched
        self._sphase, self._Mcur, self._inv_s_cur = phase, g.M[phase], g.inv_s[phase]

    def _point_covariance(self) -> np.ndarray:
        """In the steady state: the covariance of the current estimate (where the cycle stands)."""
        if self._sched is None:
            return _propagate(self.kf, self._P_ss, self._predicted)
        return self._sched.point_covariance(self._sphase, self._cyc_acc > 0, self._cyc_h > 0)

    def _leave_steady(self) -> None:
        """Back to the full recursion, from the steady state's covariance at this point of the cycle."""
        kf = self.kf
        kf.P = self._point_covariance().copy()
        kf.x = kf.x.copy()
        self._steady = False
        self._sched = None
        self._inv_s_cur = self._inv_s_ss
        self._fresh = False

    @property
    def x(self) -> np.ndarray:
        """Current estimate, shape ``(14,)`` (layout :class:`EstState`)."""
        return self.kf.x[:, 0]

    @property
    def road_scales(self) -> dict[str, float]:
        """The learnt scales of the road and body model-error intensities (1: the configured model)."""
        return {"road": 1.0, "body": 1.0} if self.adapter is None else dict(self.adapter.scales)

    def finite(self) -> bool:
        """True while every state is a finite number (a magnitude past 1e154 counts as diverged too)."""
        x = self.kf.x[:, 0]
        return math.isfinite(x.dot(x))

    def reset(self) -> None:
        """Restart from the prior: the initial state and covariance, the time-varying gain again.

        What a diverged filter needs to come back; the NIS history, the counts and the learnt road
        model stay (the current adaptation window is dropped).
        """
        self.steady = False
        self._restart()
        self.resets += 1

    def _restart(self) -> None:
        """:meth:`reset`'s work (the fall-back's too)."""
        kf = self.kf
        kf.x, kf.P = self._x0.copy(), self._P0.copy()
        self._calm = 0
        self._last_tire = None
        self.last_corner = CornerEstimate(np.zeros(2), np.zeros(2), np.zeros(2))
        self.last_quantities = np.zeros(len(QUANTITIES))
        if self.adapter is not None:
            self.adapter.restart()
        self._cyc_acc = self._cyc_h = self._pcalm = self._repeats = 0
        self._hphase = self._period = None
        self._history.clear()  # no roll-back across a restart
        self._open_cycle()

    def update(self, accel: np.ndarray, u_prev: np.ndarray) -> float:
        """Correct with ``accel = [body_f, body_r, wheel_f, wheel_r]`` (m/s^2) sampled
        while ``u_prev`` (N) acted; returns the normalised innovation squared."""
        return self._update(accel, u_prev, True)

    def _update(self, accel: np.ndarray, u_prev: np.ndarray, count: bool) -> float:
        """:meth:`update`; ``count`` False (a replayed update): its NIS is not kept again."""
        if self.max_lag:
            self._history[-1][1].append(("a", np.array(accel, dtype=float), np.array(u_prev, dtype=float)))
        if count:
            self.updates += 1
        self._gap = self._predicted  # predictions since the previous update (the event step's span)
        self._predicted = 0
        if self._steady and self._cyc_acc and self._sched is not None:
            self._leave_steady()  # a second accelerometer update in one cycle: not the pattern
        self._cyc_acc += 1
        fade = self.fade is not None
        if self._steady:  # the fused step (module docstring)
            buf, out = self._buf, self._out
            buf[0:4] = accel
            buf[4:6] = u_prev
            if fade:
                x_prior = buf[6:20].copy()
            np.dot(self._Mcur, buf[:20], out=out)
            buf[6:20] = out[8:22]
            nis = float(out[0:4].dot(out[4:8]))
            self._fresh = True
            if count:
                self.nis.append(nis)
                self.channels.add(out[0:4], self._inv_s_cur)
            if fade:
                z = self._z
                z[:, 0] = accel - self._D @ u_prev
                self._fade(out[0:4], self._inv_s_cur, x_prior, None, z)
        else:
            z = self._z
            z[:, 0] = accel - self._D @ u_prev
            kf = self.kf
            if fade:
                x_prior, P_prior = kf.x[:, 0].copy(), kf.P
            kf.update(z)
            self._fresh = False
            y = kf.y
            nis = float((y.T @ kf.SI @ y)[0, 0])
            inv_s = 1.0 / np.diag(kf.S)
            if count:
                self.nis.append(nis)
                self.channels.add(y[:, 0], inv_s)
            if fade:
                self._fade(y[:, 0], inv_s, x_prior, P_prior, z)
            self._check_steady()
        if count and self.adapter is not None and self.adapter.due:
            self._adapt()
        return nis

    def quantity_covariance(self, predictions: int | None = None) -> dict[str, object]:
        """The filter's covariance of the quantities the plant's truth frames carry (:data:`QUANTITIES`),
        ``C P C'`` with ``P`` the covariance of the current estimate: the posterior right after an
        update (the steady state's once the gain is steady, else the latest update's); after
        predictions without an update (a dropped or rejected frame) that posterior propagated
        through them, ``P <- F P F' + Q``, as the filter's own prior is. ``predictions`` given: as after
        that many predictions since the latest update (0: the corrected estimates a node records)."""
        rows, kf = self._corner_rows, self.kf
        m = self._predicted if predictions is None else predictions
        if self.steady and self._sched is not None:  # the latest update's posterior (a drop leaves this state)
            g = self._sched
            last = self._sphase if self._predicted == 0 else (self._sphase - 1) % g.period
            post = g.point_covariance(last, True, self._cyc_h > 0 if self._predicted == 0 else last == 0)
            P = _propagate(kf, post, m)
        elif self.steady:
            P = _propagate(kf, self._P_ss, m)
        else:
            P = kf.P_post if m == 0 else kf.P if m == self._predicted else _propagate(kf, kf.P_post, m)
        cov = rows @ P @ rows.T
        source = "steady state" if self.steady else "latest update"
        return {"quantities": list(QUANTITIES), "covariance": (0.5 * (cov + cov.T)).tolist(),
                "source": source if m == 0 else f"{source}, then {m} prediction(s) without update"}

    def _near(self, K: np.ndarray, limit: np.ndarray, scale: float) -> bool:
        """Whether the gain ``K`` is within ``steady_tol`` of its limit (max-abs, relative to ``scale``,
        the limit's largest magnitude)."""
        diff = K - limit
        return float(np.abs(diff, out=diff).max()) < self.steady_tol * scale

    def _heights_due(self) -> bool:
        """Whether ride-height updates come in a pattern whose next one is still due."""
        return self._hphase is not None and self._period is not None and self._hphase < self._period

    def _check_steady(self) -> None:
        """After an accelerometer update of the full recursion: its gain against the steady limit (the
        periodic one of its phase while height updates come, else the DARE's)."""
        if self.steady_tol is None:
            return
        if self._heights_due():
            g = self._due_gains()
            j = (self._hphase + 1) % self._period
            near = g is not None and self._near(self.kf.K, g.K[j], g.K_scale[j])
            self._pcalm = self._pcalm + 1 if near and self._cyc_acc == 1 else 0
            return
        if self._K_ss is None:
            return
        self._calm = self._calm + 1 if self._near(self.kf.K, self._K_ss, self._K_ss_scale) else 0

    def update_height(self, susp_defl: np.ndarray) -> None:
        """Correct with the ride-height sensors ``[s_f, s_r]`` (m), after the cycle's accelerometer update.

        Every ``M``-th cycle, the filter converges to the periodic steady state (module docstring) and
        takes its fused path; a height update out of that pattern leaves it."""
        h = np.asarray(susp_defl, dtype=float).reshape(2)
        if self.max_lag:
            self._history[-1][1].append(("h", h.copy()))
        self._calm = self._since_height = 0
        if self._steady:
            if self._sched is not None and self._sphase == 0 and self._cyc_acc == 1 and not self._cyc_h:
                self._cyc_h = 1
                hb = self._hbuf
                hb[0:2] = h
                hb[2:] = self._buf[6:20]
                np.dot(self._sched.Mh, hb, out=self._hout)
                self._buf[6:20] = self._hout[:N_STATES]
                self._out[8 + N_STATES:] = self._hout[N_STATES:]  # the quantities of the corrected x
                return
            self._leave_steady()
        self._cyc_h += 1
        self.kf.update(h.reshape(2, 1), R=self._R_defl, H=self._H_defl)
        self._fresh = False
        if self.steady_tol is not None and self._pcalm and self._hphase is not None \
                and self._hphase + 1 == self._period:  # the height update due: its gain against the limit's
            g = self._due_gains()
            if g is None or not self._near(self.kf.K, g.Kh, g.Kh_scale):
                self._pcalm = 0

    def predict(self, u: np.ndarray) -> None:
        """Propagate over one step with the commanded forces ``u`` (N); closes the cycle."""
        self._predicted += 1
        if self._steady and self._sched is not None:
            j = self._sphase
            if self._cyc_acc != 1 or self._cyc_h != (j == 0):  # a drop, a missing or an extra update
                self._leave_steady()
        if self._steady:
            buf = self._buf
            buf[20:22] = u
            np.dot(self._FB, buf[6:22], out=self._xnext)
            buf[6:20] = self._xnext
            self._fresh = False
            self._cyc_acc = self._cyc_h = 0
            if self._sched is not None:
                self._hphase = j
                self._set_phase(j + 1 if j + 1 < self._sched.period else 0)
        else:
            regular = self._close_cycle()
            self._u[:, 0] = u
            self.kf.predict(u=self._u)
            if self.steady_tol is not None and self._heights_due():  # the periodic steady state, from the next cycle
                g = self._due_gains() if regular and self._pcalm >= self.steady_cycles else None
                if g is not None and self._job is None:
                    self._enter_steady(g, (self._hphase + 1) % self._period)
                    self.steady_at = self.updates
            elif self.steady_tol is not None and self._calm >= self.steady_cycles and self._K_ss is not None \
                    and self._job is None:
                self._enter_steady(None)  # the accelerometers' steady state, from the next update
                self.steady_at = self.updates
        if self.max_lag:
            self._history[-1][2] = np.array(u, dtype=float)
            self._open_cycle()
        self._cycle_end()

    def _close_cycle(self) -> bool:
        """The end of a cycle of the full recursion: the pattern's bookkeeping; whether it was regular
        (one accelerometer update, at most one height update)."""
        acc, h = self._cyc_acc, self._cyc_h
        self._cyc_acc = self._cyc_h = 0
        regular = acc == 1 and h <= 1
        if h:
            gap = None if self._hphase is None else self._hphase + 1
            if gap != self._period:
                self._period, self._pcalm, self._repeats = gap, 0, 0
            else:
                self._repeats += 1
            self._hphase = 0
        elif self._hphase is not None:
            self._hphase += 1
            if self._period is not None and self._hphase >= self._period:
                self._pcalm = 0  # the height update that was due did not come
        if not regular:
            self._pcalm = 0
        return regular

    def corner_estimate(self) -> CornerEstimate:
        """Per-corner velocities for the control law.

        The tyre deflection rate ``zu' - zr'`` needs the road velocity, which no
        sensor sees: it is the finite difference of the estimated tyre deflection
        between two cycles (the only form an ECU can have of the paper's eq. 18).
        """
        v = self._out[8 + N_STATES:].copy() if self._fresh else self._corner_rows @ self.kf.x[:, 0]
        self.last_quantities = v
        tire = v[4:6]
        rate = np.zeros(2) if self._last_tire is None else (tire - self._last_tire) / self.dt
        self._last_tire = tuple(tire.tolist())
        self.last_corner = CornerEstimate(v[0:2], v[2:4], rate)
        return self.last_corner

    def consistency(self, alpha: float = 0.05) -> dict[str, object]:
        """Mean NIS against its two-sided chi-square bounds (``m`` = 4 per update), and per
        channel (``channels``, :meth:`ChannelNis.consistency`); the learnt road model (``road_model``)."""
        extra: dict[str, object] = {"resets": self.resets} if self.resets else {}
        if self.adapter is not None:
            a = self.adapter
            extra["road_model"] = {"adaptive": True, "scales": dict(a.scales), "windows": a.windows,
                                   "adaptations": a.adaptations, "attacks": a.attacks, "steady_gain_recomputations": self.gain_recomputations,
                                   "last_window_nis_ratio": dict(a.last_ratios)}
        if self.fade is not None:
            extra["fading"] = {"limit": self.fade, "updates": self.fades}
        if self.fallback is not None:
            extra.setdefault("road_model", {})["fallback"] = dict(self.fallback)
        if self.late_applied or self.late_rejected:
            extra["late_measurements"] = {"applied": self.late_applied, "rejected": self.late_rejected,
                                          "max_lag": self.max_lag}
        return nis_consistency(self.nis, self.channels, alpha, steady_state_from_update=self.steady_at, **extra)
