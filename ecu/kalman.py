"""filterpy's :class:`~filterpy.kalman.KalmanFilter`, imported without importing scipy.stats.

``filterpy.kalman`` is a package that imports all of filterpy's filters. Its modules bind
``filterpy.stats.logpdf`` at import, and ``filterpy.stats`` imports ``scipy.stats``, which parses
hundreds of docstrings as it loads. On the project's 2-core host that was 0.7 s of the ECU
process's 1.5 s start (``python -X importtime``). In the emulated VM, where the vcan suite runs,
Python is 25-35x slower, so it cost about 20 s per ECU process.

While ``filterpy.kalman`` is imported here, ``sys.modules["filterpy.stats"]`` is a stand-in. Its
``logpdf`` imports the real ``filterpy.stats`` at its first call and hands the call on, so a
filter's ``log_likelihood`` (which the ECU never reads; it computes its own NIS) still works. The
stand-in leaves ``sys.modules`` as soon as the import is done: a later ``import filterpy.stats``
gets the real module.

If ``filterpy.kalman`` or ``filterpy.stats`` is already imported, nothing is deferred: the
import is the plain one (tests/test_kalman_import.py).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

__all__ = ["KalmanFilter"]


def _real_logpdf(*args: Any, **kwargs: Any) -> Any:
    """``filterpy.stats.logpdf``: the real module is imported at the first call."""
    return importlib.import_module("filterpy.stats").logpdf(*args, **kwargs)


class _DeferredStats(types.ModuleType):
    """Stands in for ``filterpy.stats`` while ``filterpy.kalman`` is imported. It has ``logpdf``,
    the one name filterpy's filters import from it."""

    def __init__(self) -> None:
        super().__init__("filterpy.stats")
        self.logpdf = _real_logpdf


def _import_kalman() -> types.ModuleType:
    if "filterpy.kalman" in sys.modules or "filterpy.stats" in sys.modules:
        return importlib.import_module("filterpy.kalman")
    stand_in = _DeferredStats()
    sys.modules["filterpy.stats"] = stand_in
    try:
        return importlib.import_module("filterpy.kalman")
    finally:
        if sys.modules.get("filterpy.stats") is stand_in:
            del sys.modules["filterpy.stats"]


KalmanFilter = _import_kalman().KalmanFilter
