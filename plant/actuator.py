"""Actuator model: one force actuator per corner, between body and wheel.

An optional force limit (saturation of the command, N), optional per-corner
bounds (the range the wire can carry: the DBC's ``FORCE_F`` / ``FORCE_R``,
:func:`wire_bounds`) and an optional first-order lag ``tau f' = u_cmd - f`` (s).
The lag is linear and becomes extra states of the plant (:func:`augment`); limit
and bounds are applied to the command before the lag, so the delivered force
never exceeds them either.  Where both are given the tighter one wins, side by
side and corner by corner.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil_suspension.dbc import Contract

from .model import LinearModel, Output
from .params import ParameterError

#: the DBC signals of the actuator force demands, in corner order (front, rear)
FORCE_SIGNALS = ("FORCE_F", "FORCE_R")


def wire_bounds(contract: Contract) -> tuple[tuple[float, float], ...]:
    """Per corner ``(low, high)`` force the contract's ``ACT_CMD`` can carry: the DBC ``[min|max]``
    of :data:`FORCE_SIGNALS` (N)."""
    return tuple((float(lo), float(hi)) for lo, hi in map(contract.signal_range, FORCE_SIGNALS))


@dataclass(frozen=True, slots=True)
class Actuator:
    """Force actuator per corner.

    Parameters
    ----------
    limit : float or None
        Force limit, N (symmetric, ``|f| <= limit``); ``None`` for no limit.
    tau : float
        First-order lag time constant, s (``0`` for an ideal actuator).
        A bandwidth of ``fc`` Hz is ``tau = 1 / (2 pi fc)``.
    bounds : tuple of (low, high) per corner, or None
        Force range per corner, N (``low <= f <= high``), on top of ``limit``:
        the plant node gives the DBC's (:func:`wire_bounds`); ``None`` for none.
    """

    limit: float | None = None
    tau: float = 0.0
    bounds: tuple[tuple[float, float], ...] | None = None
    _low: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _high: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.limit is not None and not self.limit > 0:
            raise ParameterError(f"actuator limit must be > 0 N or None, got {self.limit!r}")
        if not self.tau >= 0:
            raise ParameterError(f"actuator lag tau must be >= 0 s, got {self.tau!r}")
        if self.bounds is None and self.limit is None:
            return
        bounds = np.array(self.bounds if self.bounds is not None else [(-np.inf, np.inf)], dtype=float)
        if bounds.ndim != 2 or bounds.shape[1] != 2 or not np.all(bounds[:, 0] <= bounds[:, 1]):
            raise ParameterError(f"actuator bounds must be (low, high) pairs with low <= high, got {self.bounds!r}")
        low, high = bounds[:, 0], bounds[:, 1]
        if self.limit is not None:
            low, high = np.maximum(low, -self.limit), np.minimum(high, self.limit)
            if not np.all(low <= high):
                raise ParameterError(f"actuator limit {self.limit:g} N leaves no force inside the bounds "
                                     f"{self.bounds!r}")
        object.__setattr__(self, "_low", low)
        object.__setattr__(self, "_high", high)

    @property
    def saturates(self) -> bool:
        """True when a limit or bounds can clip the command (the actuator is then nonlinear)."""
        return self._low is not None

    def range(self) -> tuple[tuple[float, float], ...] | None:
        """The force the actuator delivers, ``(low, high)`` per corner (N), limit and bounds
        combined (one pair for all corners when only ``limit`` is given); None when unlimited."""
        if self._low is None or self._high is None:
            return None
        return tuple((float(lo), float(hi)) for lo, hi in zip(self._low, self._high))

    def clip(self, u: np.ndarray) -> np.ndarray:
        """The command as the actuator can follow it (saturated at the limit and the bounds)."""
        if self._low is None:
            return u
        return np.clip(u, self._low, self._high)

    def corner_bounds(self, corners: int) -> tuple[tuple[float, float], ...] | None:
        """``(low, high)`` of each of ``corners`` corners as floats (what :meth:`clip` broadcasts),
        for :func:`clip_float`; None when the actuator does not saturate."""
        if self._low is None or self._high is None:
            return None
        low, high = np.broadcast_to(self._low, (corners,)), np.broadcast_to(self._high, (corners,))
        return tuple((float(lo), float(hi)) for lo, hi in zip(low, high))


def clip_float(v: float, low: float, high: float) -> float:
    """``np.clip(v, low, high)`` of one float (bounds not NaN), bit for bit: NaN stays NaN and a
    value equal to a bound stays itself (a signed zero keeps its sign), as numpy's clip keeps it;
    without numpy's cost on a two-element command (several microseconds a step)."""
    v = low if v < low else v
    return high if v > high else v


@dataclass(frozen=True)
class ActuatedModel:
    """The vehicle with its actuators: ``x' = A x + Bc u_cmd + Br w``.

    ``n_vehicle`` leading states are the vehicle's; any further states are the
    delivered actuator forces.  ``outputs`` take the command as input (``Du``
    multiplies ``u_cmd``; with a lag that is zero and the force states carry it).
    """

    vehicle: LinearModel
    actuator: Actuator
    A: np.ndarray
    Bc: np.ndarray
    Br: np.ndarray
    outputs: dict[str, Output]
    force_C: np.ndarray  # delivered force = force_C x + force_D u_cmd
    force_D: np.ndarray

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_vehicle(self) -> int:
        return self.vehicle.n_states

    def embed(self, C_vehicle: np.ndarray) -> np.ndarray:
        """Extend a row (or rows) over the vehicle states to the full state."""
        C_vehicle = np.atleast_2d(C_vehicle)
        pad = np.zeros((C_vehicle.shape[0], self.n_states - self.n_vehicle))
        return np.hstack([C_vehicle, pad])


def augment(model: LinearModel, actuator: Actuator) -> ActuatedModel:
    """Add the actuator lag states to ``model`` (none for ``tau == 0``)."""
    n, nc = model.n_states, model.n_corners
    if actuator.tau == 0.0:
        return ActuatedModel(
            model, actuator, model.A, model.Bu, model.Br, dict(model.outputs),
            np.zeros((nc, n)), np.eye(nc),
        )
    A = np.block([[model.A, model.Bu], [np.zeros((nc, n)), -np.eye(nc) / actuator.tau]])
    Bc = np.vstack([np.zeros((n, nc)), np.eye(nc) / actuator.tau])
    Br = np.vstack([model.Br, np.zeros((nc, model.Br.shape[1]))])
    outputs = {
        k: Output(np.concatenate([o.C, o.Du]), np.zeros(nc), o.Dr, o.unit)
        for k, o in model.outputs.items()
    }
    force_C = np.hstack([np.zeros((nc, n)), np.eye(nc)])
    return ActuatedModel(model, actuator, A, Bc, Br, outputs, force_C, np.zeros((nc, nc)))
