"""Helper for tests: user control laws loaded by import path ``_user_law:Name``.

Not a test module (no ``test_`` prefix); pytest puts ``tests/`` on ``sys.path``.
"""

from __future__ import annotations

import numpy as np


class HalfSkyhook:
    """A user law: ``F = -c * zs'`` (a plain class, not a ControlLaw subclass)."""

    def __init__(self, c: float = 1000.0) -> None:
        self.c = float(c)

    def __call__(self, est) -> np.ndarray:
        return -self.c * np.asarray(est.body_vel, dtype=float)


class NotALaw:
    """Constructible but not callable: make_law must refuse it."""

    def __init__(self) -> None:
        pass


NOT_A_CLASS = 42
