"""Changes of the estimator's model while it runs: the learnt road model's new gains, spread over cycles,
and the fall-back to a road model that needs no ride height.

New gains in steps (:mod:`ecu.riccati`): a new road model (:mod:`ecu.adaptive`), a new height
pattern and a fall-back each need new steady gains. They are computed one bounded step per cycle
(half a doubling iteration or a piece of one phase of the recursion: medians 8-65 us per step at load
3.3, 38 us over all steps of a 30 s run) at the end of :meth:`~ecu.estimator.Estimator.predict`, and
installed at that cycle boundary once
complete (45 steps for the DARE, 83 for a periodic steady state: that many cycles). Until then the
filter goes on with what it has:

* in the steady state, the previous steady gains and the previous ``Q`` (a steady filter of a slightly
  wrong ``Q`` is stable and near-optimal; installing both at once keeps the covariances it reports
  those of the gains it uses);
* in the full recursion, the new ``Q`` at once (the recursion's own gains follow it); the switch to the
  steady path waits for the new target.

While a computation runs (or the height is awaited, below) :meth:`steady_ready` is False, so the ECU's
float fast path (:mod:`ecu.steady`, which calls no :meth:`predict`) leaves the cycle to the full path,
where the steps run. Everything counts cycles, nothing reads a clock: a lock-step run is the same to the bit.

Fall-back without the ride height: the velocity road model (``zr' = r``) needs the ride height, which
ties the absolute velocities to the road (without it the body and wheel velocities drift: 430-780 %
error over 30 s, issue 14). When ``height_timeout`` is set and no :meth:`update_height` came within that
time (from the start, or since the latest one: a plant without the frame, a silent sensor, a car without
the sensor), the filter restarts from the prior of :data:`FALLBACK` (the displacement model of 10 mm,
25 ms, model error 1e-6, fixed, no event step: the configuration that works without height), and keeps it for the run
(later heights are applied to it). :attr:`fallback` says when and why; the report
(:meth:`~ecu.estimator.Estimator.consistency`, ``road_model``) carries it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .adaptive import GROUPS
from .periodic import MAX_PATTERNS, PeriodicGains, periodic_gains
from .process import build_process
from .riccati import GainJob, dare_steps, periodic_steps
from .road_models import DEFAULT_ROAD_MODEL, select_road_model
from .steady import SteadyCycle

#: what the estimator falls back to without the ride height (issue 14's "today": works without it)
FALLBACK: dict[str, Any] = {"road_model": DEFAULT_ROAD_MODEL, "accel_model_psd": 1e-6, "adapt": None, "fade": None}
#: the default wait for the first (or the next) ride-height update before the fall-back, s
#: (the height frame's cycle is 10 ms: ten of them missing)
HEIGHT_TIMEOUT = 0.1


def _model_steps(F, H, Q, R, Hh, Rh, D, rows, period):
    """The steady gains of a new ``Q``: the DARE's, then (``period``) the periodic ones."""
    dare = yield from dare_steps(F, H, Q, R)
    periodic = None
    if period is not None and dare[0] is not None:
        periodic = yield from periodic_steps(F, Q, H, R, Hh, Rh, D, rows, period)
    return dare, periodic


class ModelSwitch:
    """The gain computations in steps and the height fall-back (a mixin of :class:`~ecu.estimator.Estimator`)."""

    def _init_switch(self, height_timeout: float | None) -> None:
        self._job: GainJob | None = None
        self.gain_jobs = 0  # computations installed
        self._since_height = 0  # cycles since the latest height update (or the start)
        self._height_wait = None if height_timeout is None else max(1, round(height_timeout / self.dt))
        self.height_timeout = height_timeout
        self.fallback: dict[str, Any] | None = None
        self._replaying = False

    def update_late(self, accel: np.ndarray, u_prev: np.ndarray, steps_late: int,
                    height: np.ndarray | None = None) -> float:
        """:meth:`~ecu.late.LateMeasurements.update_late`; its replay of past cycles is not a cycle of the
        ECU: no computation step, no count of cycles without the height (a late ``height`` applied is
        ``steps_late`` cycles old)."""
        since, self._replaying, refused = self._since_height, True, self.late_rejected
        try:
            return super().update_late(accel, u_prev, steps_late, height)
        finally:
            if height is not None and self.late_rejected == refused:
                since = min(since, steps_late)
            self._replaying, self._since_height = False, since

    def steady_ready(self) -> bool:
        """:meth:`SteadyCycle.steady_ready`, and no gain computation running (the float path hands an
        event step of :mod:`ecu.fading` back before it changes anything, and ends its cycle with
        :meth:`_cycle_end`: the height's wait goes on there)."""
        return self._job is None and SteadyCycle.steady_ready(self)

    def _awaiting(self) -> bool:
        """Whether the fall-back may still come: a model that needs the height, and a timeout."""
        return self._height_wait is not None and self.fallback is None and self.road_model.kind == "velocity"

    # ---------------------------------------------------------------- gains in steps
    def _start_model_job(self, Q: np.ndarray) -> None:
        """New steady gains for ``Q`` (replaces any computation running)."""
        kf = self.kf
        period = self._sched.period if self._steady and self._sched is not None else None
        self._job = GainJob("model", Q, _model_steps, kf.F, kf.H, Q, kf.R, self._H_defl, self._R_defl, self._D,
                            self._corner_rows, period)

    def _gains(self, period: int) -> PeriodicGains | None:
        """The periodic steady state for a height update every ``period`` cycles, at once (tens of ms:
        not in a cycle; a test's or a caller's set-up), cached per ``Q`` as the computations in steps are."""
        if period not in self._periodic:
            kf = self.kf
            self._periodic[period] = periodic_gains(kf.F, kf.Q, kf.H, kf.R, self._H_defl, self._R_defl, self._D,
                                                    self._corner_rows, period)
        return self._periodic[period]

    def _due_gains(self) -> PeriodicGains | None:
        """The periodic steady state of the pattern seen, once it held two periods and at most
        ``MAX_PATTERNS`` per ``Q`` (irregular input, a fuzzer, must not start computation after computation);
        ``None`` until it is computed (in steps, then cached)."""
        if self._period in self._periodic:
            return self._periodic[self._period]
        if self._repeats >= 2 and len(self._periodic) < MAX_PATTERNS and self._job is None:
            kf = self.kf
            self._job = GainJob("pattern", (self._period, kf.Q), periodic_steps, kf.F, kf.Q, kf.H, kf.R,
                                self._H_defl, self._R_defl, self._D, self._corner_rows, self._period)
        return None

    def _cycle_end(self) -> None:
        """The end of a cycle (:meth:`predict`): one step of a running computation; the height's wait."""
        if self._replaying:
            return
        self._since_height += 1
        if self._awaiting() and self._since_height >= self._height_wait:
            self._fall_back()
        job = self._job
        if job is None or not job.step():
            return
        self._job = None
        if job.kind == "pattern":
            period, Q = job.key
            if Q is self.kf.Q:  # still the Q it was made for
                self._periodic[period] = job.result
            return
        self._install(job.key, *job.result)

    def _install(self, Q: np.ndarray, dare: tuple, periodic) -> None:
        """A completed model computation: the new ``Q`` and its steady gains, at a cycle boundary."""
        if dare[0] is None:  # the DARE failed: keep the previous model
            return
        kf = self.kf
        sched = self._sched if self._steady else None
        if sched is not None and (periodic is None or periodic.period != sched.period):
            self._leave_steady()
            sched = None
        kf.Q = Q
        self._set_gain(dare)
        if periodic is not None:
            self._periodic[periodic.period] = periodic
        self.gain_jobs += 1
        self._history.clear()  # no roll-back across a change of the model
        self._open_cycle()
        if sched is not None:  # the periodic steady path goes on with the new gains
            self._sched = periodic
            self._set_phase(self._sphase)
            self.gain_recomputations += 1
        elif self._steady:  # the steady path goes on with the new gain
            kf.K, kf.P, kf.SI = self._K_ss.copy(), self._P_ss.copy(), self._SI_ss.copy()
            self.gain_recomputations += 1
        else:
            self._calm = self._pcalm = 0  # the target gain moved: the switch waits for the gain to near it again

    def _adapt(self) -> None:
        """A full adaptation window: new scales -> new ``Q`` -> new steady gains, in steps (module docstring)."""
        inv_s = self._inv_s_ss if self._inv_s_ss is not None else 1.0 / np.diag(self.kf.S)
        share = 1.0 - np.diag(self.kf.R) * inv_s  # the part of S_ii that is not sensor noise
        # the road group's only: the body channels' S is nearly all sensor noise, and a window's NIS
        # noise divided by that share would walk the body scale (adaptive.MIN_SHARE)
        scales = self.adapter.take({"road": float(share[list(GROUPS["road"])].mean())})
        if scales is None:
            return
        p = self._Q_parts
        Q = p["road"] * scales["road"] + p["body"] * scales["body"] + p["rest"]  # Q = Q_road s_road + Q_body s_body + Q_rest
        if not self._steady:  # the full recursion follows the new Q at once; the steady target comes in steps
            self.kf.Q = Q
            self._periodic.clear()
            self._calm = self._pcalm = 0
        self._start_model_job(Q)

    # ---------------------------------------------------------------- the fall-back
    def _fall_back(self) -> None:
        """To :data:`FALLBACK`, from its prior (module docstring)."""
        self.steady = False
        self._job = None
        road = select_road_model(FALLBACK["road_model"])
        proc = build_process(self.cal, self.dt, self.noise, road, FALLBACK["accel_model_psd"])
        kf = self.kf
        kf.F, kf.B, kf.H, kf.Q = proc.F, proc.B, proc.H, proc.Q()
        kf.x, kf.P = np.zeros_like(kf.x), proc.P0.copy()
        self._x0, self._P0 = kf.x.copy(), kf.P.copy()
        self._Q_parts = proc.Q_parts
        self._FB[:] = np.hstack([proc.F, proc.B])
        self.fallback = {"at_update": self.updates, "from": self.road_model.kind, "to": road.kind,
                         "reason": f"no ride height for {self.height_timeout:g} s"}
        self.road_model = road
        self.adapter = None
        self.fade = None  # FALLBACK has none (its displacement model takes a road step as its own noise)
        self.channels.on_fold = None
        self._K_ss = self._P_ss = self._SI_ss = self._inv_s_ss = None  # until the new DARE's gain is in
        self._inv_s_cur = None
        self._periodic.clear()
        self._restart()
        self._start_model_job(kf.Q)
