"""Errors raised by the runtime shell (clock, loop, bus, node).

All derive from :class:`dbc.errors.HilError`; each leaf also inherits a builtin,
so callers may catch ``OSError`` / ``ValueError`` / ``RuntimeError`` generically.
"""

from __future__ import annotations

from hil_suspension.dbc.errors import HilError

__all__ = ["BusUnavailableError", "RuntimeConfigError", "NodeStateError", "LockstepStall"]


class BusUnavailableError(HilError, OSError):
    """A CAN bus could not be opened; the message is one line that says how to fix it."""


class RuntimeConfigError(HilError, ValueError):
    """A runtime object got an invalid parameter (period, capacity, bitrate, channel name, ...)."""


class NodeStateError(HilError, RuntimeError):
    """A node was asked to do something its life cycle does not allow (start twice, restart)."""


class LockstepStall(HilError, RuntimeError):
    """A cooperative lock-step step (:mod:`runtime.coop`) whose answer can never come."""
