"""Helper for tests: a user control law whose demand is not finite for a window of control cycles,
loaded by import path ``_nan_law:NanWindow`` (the ECU's ESTIMATOR_DIVERGENCE path for a law's demand).

Not a test module (no ``test_`` prefix); pytest puts ``tests/`` on ``sys.path``.
"""

from __future__ import annotations

import numpy as np


class NanWindow:
    """``F = -c * zs'`` (a sky-hook), but NaN in control cycles ``start .. start + cycles - 1`` (the
    ECU's cycle count from 0; the ECU passes it because ``wants_cycle_inputs`` is true). An estimate
    without a cycle (``hil run``'s offline reference simulation) gets the sky-hook only."""

    wants_cycle_inputs = True

    def __init__(self, start: float = 200.0, cycles: float = 30.0, c: float = 1000.0) -> None:
        self.start, self.end, self.c = int(start), int(start) + int(cycles), float(c)

    def __call__(self, est) -> np.ndarray:
        cycle = getattr(est, "cycle", None)
        if cycle is not None and self.start <= cycle < self.end:
            return np.full(2, np.nan)
        return -self.c * np.asarray(est.body_vel, dtype=float)
