"""The ECU cycle as it was before its hot path moved to Python floats: the reference ``hil bench ecu``
times the new path against in the same run, and the tests compare command frames with.

:class:`NumpyEcuCore` is :class:`~hil_suspension.ecu.core.EcuCore` with its former numpy steps: the
sensor set as a numpy array, ``np.asarray`` / ``np.isfinite`` / ``np.clip`` on the 2-element force and
``np.where`` / ``np.any`` on the 4 stuck counters, every cycle through the full path. With
``Codec(compiled=False)`` (cantools' own codec for every message) it is the whole former path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hil_suspension.ecu.core import EcuCore

__all__ = ["NumpyEcuCore"]


class NumpyEcuCore(EcuCore):
    """:class:`EcuCore` with the numpy steps it had before (same arguments, same results), and its full
    path every cycle (no steady fast path)."""

    steady_fast_path = False

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        ranges = [self.codec.contract.signal_range(name) for name in ("FORCE_F", "FORCE_R")]
        self._force_lo = np.array([r[0] for r in ranges])
        self._force_hi = np.array([r[1] for r in ranges])
        self._np_last_raw = np.full(4, np.nan)
        self._np_same = np.zeros(4, dtype=int)

    def _take_sensor_set(self) -> tuple[Any, int] | None:
        front, rear = self._latest  # (counter, body_accel, wheel_accel, stamp, ...) per axle
        if front is None or rear is None or front[0] != rear[0]:
            return None
        self._latest[0] = self._latest[1] = None
        accel = np.array([front[1], rear[1], front[2], rear[2]])
        return accel, front[0]

    def _demand(self, corner: Any) -> tuple[float, float]:
        u = np.asarray(self.law(corner), dtype=float)
        if not np.all(np.isfinite(u)):
            return self._not_finite()
        u = np.clip(u, self._force_lo, self._force_hi)
        return float(u[0]), float(u[1])

    def _stuck(self, accel: Any) -> bool:
        same = accel == self._np_last_raw
        self._np_same = np.where(same, self._np_same + 1, 1)
        self._np_last_raw = accel
        return bool(np.any(self._np_same >= self.stuck_count))
