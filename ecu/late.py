"""Late (out-of-sequence) accelerometer measurements: the estimator's per-cycle history and its roll-back.

A frame whose sensor time stamp says it was sampled ``L`` cycles ago is applied at its own step,
not as the current one: the filter keeps, per cycle (the latest ``max_lag`` and the current one),
its state at the start of the cycle (``x``; ``P`` while not steady, the steady phase while steady;
the bookkeeping of the measurement pattern), the updates applied in it and the force it
predicted with. :meth:`LateMeasurements.update_late` rolls back to the start of the measurement's
cycle, applies it there and replays the later cycles through the same update and predict code,
so the result is the filter's had the frame come in time (exactly: the same operations in the same
order), and a late frame that fills a dropped cycle restores the periodic steady state the drop
had left. The mixin is :class:`~ecu.estimator.Estimator`'s; it holds no state of its own.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil_suspension.dbc.values import check_int

from .nominal import N_STATES


class LateMeasurements:
    """:meth:`update_late` and the history it rolls back on (a mixin of :class:`~ecu.estimator.Estimator`)."""

    def _open_cycle(self) -> None:
        """A new cycle's history record: ``[snapshot at its start, its updates, its force]``."""
        if self.max_lag:
            steady = self._steady
            self._history.append([(self.kf.x[:, 0].copy(), None if steady else self.kf.P.copy(), steady,
                                   self._sched, self._sphase, self._hphase, self._period, self._pcalm, self._calm,
                                   self._predicted), [], None])

    def _restore(self, snap: tuple) -> None:
        """Back to the start of a recorded cycle."""
        x, P, steady, sched, phase, self._hphase, self._period, self._pcalm, self._calm, predicted = snap
        kf = self.kf
        self._steady = False
        kf.x = x.reshape(N_STATES, 1).copy()
        if steady:
            self._enter_steady(sched, phase)
        else:
            kf.P = P.copy()
            self._sched, self._inv_s_cur = None, self._inv_s_ss
        self._predicted = predicted
        self._cyc_acc = self._cyc_h = 0
        self._fresh = False

    def update_late(self, accel: np.ndarray, u_prev: np.ndarray, steps_late: int,
                    height: np.ndarray | None = None) -> float:
        """Correct with ``accel`` sampled ``steps_late`` cycles before the current one (0: :meth:`update`)
        while ``u_prev`` acted: applied at its own step (an out-of-sequence measurement). The filter
        rolls back to the start of that cycle, applies it there (after that cycle's own accelerometer
        updates, before its height update), replays the later cycles' updates and predictions, and
        is where it would be had the measurement come in time. Returns its NIS against its own step's
        prediction, kept once (replayed updates are not kept again); later than ``max_lag`` (or before
        a reset or a change of the learnt road model): not applied, NaN, counted in ``late_rejected``.
        ``height``: the ride height sampled at the same step, applied there after it (as
        :meth:`update_height` right after an :meth:`update` in time would be); not applied when refused."""
        steps = check_int(steps_late, "steps_late", low=0)
        if steps == 0:
            nis = self.update(accel, u_prev)
            if height is not None:
                self.update_height(height)
            return nis
        if steps > self.max_lag or steps >= len(self._history):
            self.late_rejected += 1
            return math.nan
        records = [self._history.pop() for _ in range(steps + 1)][::-1]
        self._restore(records[0][0])
        self._open_cycle()
        nis = math.nan
        for i, (_, events, u) in enumerate(records):
            if i == 0:
                late = [("late",)] if height is None else [("late",), ("h", height)]
                events = [e for e in events if e[0] == "a"] + late + [e for e in events if e[0] == "h"]
            for e in events:
                if e[0] == "a":
                    self._update(e[1], e[2], False)
                elif e[0] == "h":
                    self.update_height(e[1])
                else:
                    nis = self._update(accel, u_prev, True)
            if u is not None:
                self.predict(u)
        self.late_applied += 1
        return nis


def describe_late_sets(late: dict[str, Any]) -> str:
    """One line on the late sensor sets of :meth:`EcuCore.report` (``late_sets``), for the run report."""
    if not late["stamped"]:
        return ("late sensor sets: not detectable (this contract's sensor frames carry no sample stamp, as the "
                "plain classical-CAN one): a late set is used as a fresh one")
    dropped = late.get("heights_dropped", 0)
    return (f"late sensor sets (by their sample stamp): {late['applied']} applied at their own step (up to "
            f"{late['max_lateness_steps']} steps late, each with the ride height of its step), {late['too_late']} "
            f"too late (over {late['max_lag_steps']} steps, or older than the filter's history: not used, missing "
            f"to the supervision), {late['duplicate']} already applied (not used again)"
            + (f"; {dropped} ride heights dropped (their set was superseded: not applied at another step)"
               if dropped else ""))
