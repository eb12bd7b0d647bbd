"""When a sensor set was sampled: its lateness from the sample stamp, and the ride height of its step
(a mixin of :class:`~ecu.core.EcuCore`, whose state it uses; the module docstring of :mod:`ecu.core`
describes the stamps and late sets).

The reference is the smallest stamp age seen (the transport's own delay). A real-time loop over a
quarter period past its deadline (:attr:`EcuCore.woke_late`) can find the plant's next step's set,
one step "timelier" than the reference: that set is used as the current one and the reference
stays (moving it there made every later set one step late). The ride height comes before its
step's SENS_REAR, so it belongs to the next set to complete, and a late set takes it to its own step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: sets in a row refused for their stamp (too late, or sampled after this step by more than any delay
#: explains) after which the ECU takes the next set's timing as the new reference
RESYNC_SETS = 50


class SetTiming:
    """The sets' timing for :class:`~ecu.core.EcuCore`: stamp lateness, the paired ride height, the correction."""

    # EcuCore's state these methods use (set in EcuCore.__init__)
    estimator: Any
    late: Any  # Counter of the late sets' outcomes
    max_lag: int
    max_lateness: int
    use_height: bool
    woke_late: bool
    heights_dropped: int
    _latest: list[Any]
    _height: Any
    _height_set: tuple | None
    _stamp_mod: int | None
    _age_base: int | None
    _stamp_refusals: int
    _u_prev: tuple[float, float]
    _forces: list[tuple[float, float]]
    _ring: int
    _applied: list[int]

    def _pair_height(self) -> None:
        """The pending height belongs to the set just completed (its step's: the height comes before its
        SENS_REAR), so a late set takes it to its own step too (:meth:`_full_cycle`)."""
        front = self._latest[0]
        self._height_set = (front[0], front[3])

    def _take_height(self, counter: int, stamp: int | None) -> np.ndarray | None:
        """The pending height if it belongs to the set ``(counter, stamp)`` being used (then taken), else
        None: kept while its set has not completed; dropped (counted) when that set was superseded."""
        h = self._height
        if not self.use_height or h is None or self._height_set is None:
            return None
        self._height = None
        if self._height_set != (counter, stamp):
            self.heights_dropped += 1
            return None
        return np.array([h.susp_defl_front, h.susp_defl_rear])

    def _lateness(self, step: int, stamp: int | None) -> int:
        """Steps the set sampled at ``stamp`` is late at ECU step ``step`` (0: timely; 0 without a stamp).

        The stamp is unwrapped against the step (the nearest step with that stamp), so its age is
        ``step - sample``; the lateness counts from the smallest age seen while the loop was on time
        (:attr:`woke_late` false: a timelier set found late in the period is timely, the reference kept)."""
        if stamp is None or self._stamp_mod is None:
            return 0
        mod = self._stamp_mod
        age = (step - stamp) % mod
        if age > mod // 2:  # sampled "after" this step: the two step counts are offset (real time)
            age -= mod
        base = self._age_base
        if base is None or base - self.max_lag <= age < base:  # a timelier set: the transport's own delay
            if self.woke_late:  # perhaps sampled after this step: the loop woke late in its period, past
                return 0  # the plant's next step; used as the current set, the reference kept (or not yet set)
            self._age_base = base = age
        elif age < base:  # from further in the future than any delay explains: refused, base kept
            return -1
        return age - base

    def _refused_stamp(self, reason: str) -> None:
        """Count a set refused for its stamp; after :data:`RESYNC_SETS` in a row the timing changed (a
        restarted plant, another offset between the nodes' step counts): the next set sets it again."""
        self.late[reason] += 1
        self._stamp_refusals += 1
        if self._stamp_refusals >= RESYNC_SETS:
            self._age_base, self._stamp_refusals = None, 0
            self.late["resync"] += 1

    def _correct(self, accel: tuple[float, float, float, float], step: int, lateness: int,
                 height: np.ndarray | None = None) -> float | None:
        """The Kalman correction with the set sampled ``lateness`` steps before ``step`` (and the ride
        ``height`` of its step, if one came with it): at once when timely, at its own step when late (with
        the force that acted then: the one of the cycle before it); its NIS, or None when the filter's
        history no longer reaches its step (after a reset)."""
        est, sample = self.estimator, step - lateness
        if lateness == 0:
            nis = est.update(np.array(accel), np.array(self._u_prev))
            if height is not None:
                est.update_height(height)
        else:
            refused = est.late_rejected
            nis = est.update_late(np.array(accel), np.array(self._forces[(sample - 1) % self._ring]), lateness,
                                  height)
            if est.late_rejected != refused:
                self.late["too_late"] += 1
                return None
            self.late["applied"] += 1
            self.max_lateness = max(self.max_lateness, lateness)
        self._applied[sample % self._ring] = sample
        return nis
