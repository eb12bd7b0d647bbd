"""Actuator model: one force actuator per corner, between body and wheel.

An optional force limit (saturation of the command, N) and an optional
first-order lag ``tau f' = u_cmd - f`` (s).  The lag is linear and becomes extra
states of the plant (:func:`augment`); the limit is applied to the command before
the lag, so the delivered force never exceeds it either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import LinearModel, Output
from .params import ParameterError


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
    """

    limit: float | None = None
    tau: float = 0.0

    def __post_init__(self) -> None:
        if self.limit is not None and not self.limit > 0:
            raise ParameterError(f"actuator limit must be > 0 N or None, got {self.limit!r}")
        if not self.tau >= 0:
            raise ParameterError(f"actuator lag tau must be >= 0 s, got {self.tau!r}")

    def clip(self, u: np.ndarray) -> np.ndarray:
        """The command as the actuator can follow it (saturated at the limit)."""
        if self.limit is None:
            return u
        return np.clip(u, -self.limit, self.limit)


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
