"""The plant's numerical core: the half car stepped at the control rate (no I/O, no clock).

One step ``k`` of the HIL loop, as the plant node drives it::

    accel = core.sense()           # accelerometers at t_k, force of step k-1 acting
    ...                            # frames out, command for step k in
    core.advance(u_cmd)            # actuator (limit, lag), then x_{k+1} = Phi x_k + ...

:meth:`advance` records every output needed for the metrics at ``t_k`` with the
force of step ``k``, exactly as :func:`hil_suspension.sim.offline.simulate` samples them, so
the HIL run and its offline ideal-state twin are compared on equal terms.
Records live in preallocated arrays (no allocation on the hot path).
"""

from __future__ import annotations

import math

import numpy as np

from hil_suspension.dbc.errors import HilError

from .actuator import Actuator, augment, clip_float
from .discrete import zoh
from .metrics import vehicle_metrics
from .model import LinearModel, build_model
from .params import HalfCarParams
from .sensors import Accelerometers, SensorConfig

#: outputs recorded for the metrics and the estimator evaluation
RECORDED = (
    "body_accel", "pitch_accel",
    "body_accel_front", "body_accel_rear", "wheel_accel_front", "wheel_accel_rear",
    "tire_deflection_front", "tire_deflection_rear", "tire_load_front", "tire_load_rear",
    "susp_deflection_front", "susp_deflection_rear",
    "body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear",
)
SENSED = ("body_accel_front", "body_accel_rear", "wheel_accel_front", "wheel_accel_rear")
TRUTH = ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear",
         "susp_deflection_front", "susp_deflection_rear", "tire_deflection_front", "tire_deflection_rear")


# np.dot gives what ``@`` gives here (the same BLAS product), through fewer layers
_dot, _isfinite = np.dot, math.isfinite


class PlantDivergedError(HilError, RuntimeError):
    """The simulated vehicle's state grew without bound (an unstable loop)."""


class PlantCore:
    """The half car, its actuators, its road and its accelerometers, one step at a time.

    Parameters
    ----------
    params : the vehicle
    zr : road displacement under each wheel, ``(2, n_steps + 1)`` (m)
    dt : step (s), the control period from the DBC
    actuator : force limit and lag
    sensors : accelerometer noise and bias (seeded)
    """

    def __init__(self, params: HalfCarParams, zr: np.ndarray, dt: float,
                 actuator: Actuator | None = None, sensors: SensorConfig | None = None) -> None:
        self.params = params
        self.model: LinearModel = build_model(params)
        self.actuator = actuator or Actuator()
        plant = augment(self.model, self.actuator)
        self.plant = plant
        self.dt = dt
        Phi, Gamma = zoh(plant.A, np.hstack([plant.Bc, plant.Br]), dt)
        self._Phi, self._Gu, self._Gr = Phi, Gamma[:, :2], Gamma[:, 2:]
        self._W = np.diff(np.asarray(zr, dtype=float), axis=1) / dt
        self.n_steps = self._W.shape[1]
        self._C = np.vstack([plant.outputs[n].C for n in RECORDED])
        self._Du = np.vstack([plant.outputs[n].Du for n in RECORDED])
        self._Dr = np.vstack([plant.outputs[n].Dr for n in RECORDED])
        idx = {n: i for i, n in enumerate(RECORDED)}
        self._sense_rows = [idx[n] for n in SENSED]
        self._truth_rows = [idx[n] for n in TRUTH]
        self._Cs = self._C[self._sense_rows]
        self._Dus = self._Du[self._sense_rows]
        self._force_C, self._force_D = plant.force_C, plant.force_D
        self.sensors = Accelerometers(sensors or SensorConfig(), dt)
        # one step as one product: [records; forces; x_{k+1}] = M [x_k; u_k; w_k] (see advance), written
        # straight into the step's row of the history (records, forces and the state at once)
        n, nf = plant.n_states, self._force_C.shape[0]
        zeros = np.zeros((nf, self._Gr.shape[1]))
        self._M = np.block([[self._C, self._Du, self._Dr], [self._force_C, self._force_D, zeros],
                            [Phi, self._Gu, self._Gr]])
        self._rows = (len(RECORDED), len(RECORDED) + nf)
        self._z = np.zeros(self._M.shape[1])  # [x; u; w], filled in place each step
        self._u_at = (n, n + self._Gu.shape[1])
        #: one row per step: [records; forces; x_{k+1}] (``records``, ``forces`` are views of it)
        self._history = np.zeros((self.n_steps, self._M.shape[0]))
        self._w_rows = np.ascontiguousarray(self._W.T)  # w_k as a contiguous row
        self._Ct = np.ascontiguousarray(self._C[self._truth_rows])
        self.x = np.zeros(n)
        self.k = 0
        # the command of the previous step as actuated: z's u slot, which holds it until the next advance
        self._u_prev = self._z[self._u_at[0]:self._u_at[1]]
        # the two corners' command saturated with floats (clip_float: np.clip's result, bit for bit)
        self._bounds = self.actuator.corner_bounds(2) if self._u_at[1] - self._u_at[0] == 2 else None
        # the per-step products as the matrices' own dot (np.dot's product without its dispatch layer)
        self._sense_dots = (self._Cs.dot, self._Dus.dot)
        self._step_dot = self._M.dot

    @property
    def records(self) -> np.ndarray:
        """Recorded outputs (layout ``RECORDED``) per step, ``(len(RECORDED), n_steps)`` (a view)."""
        return self._history[:, :self._rows[0]].T

    @property
    def forces(self) -> np.ndarray:
        """Actuator forces per step, ``(2, n_steps)`` (a view)."""
        return self._history[:, self._rows[0]:self._rows[1]].T

    @property
    def done(self) -> bool:
        return self.k >= self.n_steps

    def true_accel(self) -> np.ndarray:
        """True ``[body_f, body_r, wheel_f, wheel_r]`` at ``t_k`` with the previous step's command."""
        return _dot(self._Cs, self.x) + _dot(self._Dus, self._u_prev)

    def sense(self) -> np.ndarray:
        """Accelerometer readings at ``t_k`` (m/s^2, before the wire's range and resolution)."""
        cs, dus = self._sense_dots
        return self.sensors.read(cs(self.x) + dus(self._u_prev))  # true_accel(), inline

    def truth(self) -> np.ndarray:
        """True corner velocities, suspension and tyre deflections at ``t_k`` (layout ``TRUTH``)."""
        return _dot(self._Ct, self.x)

    def advance(self, u_cmd: np.ndarray) -> None:
        """Apply the command for step ``k`` (through the actuator) and step to ``k + 1``."""
        k = self.k
        # y = C x + Du u + Dr w;  f = force_C x + force_D u;  x' = Phi x + Gu u + Gr w, as one product
        z, (a, b), f = self._z, self._u_at, self._rows[1]
        bounds = self._bounds
        if bounds is not None and len(u_cmd) == 2:
            (lo_f, hi_f), (lo_r, hi_r) = bounds
            z[a] = clip_float(float(u_cmd[0]), lo_f, hi_f)
            z[a + 1] = clip_float(float(u_cmd[1]), lo_r, hi_r)
        else:
            z[a:b] = self.actuator.clip(np.asarray(u_cmd, dtype=float))
        z[b:] = self._w_rows[k]
        row = self._history[k]
        self._step_dot(z, row)
        self.x = x = row[f:]
        z[:a] = x
        self.k = k + 1
        if not _isfinite(x.dot(x)) and not np.isfinite(x).all():  # x.x finite: every entry finite
            raise PlantDivergedError(f"plant state became non-finite at step {k} (t = {k * self.dt:.3f} s)")

    def outputs(self) -> dict[str, np.ndarray]:
        """Recorded outputs of the steps done so far."""
        return {n: self._history[:self.k, i].copy() for i, n in enumerate(RECORDED)}

    def metrics(self, settle: float = 0.0) -> dict[str, float]:
        return vehicle_metrics(self.outputs(), self.model.corners, self.model.static_loads, self.dt, settle)
