"""The estimator's process and measurement model: the nominal half car with its accelerometer biases
and road states, discretised exactly at the control step.

Continuous model (state layout :class:`~ecu.nominal.EstState`)::

    x' = A x + Bc u + Gw w,   E[w w'] = Qc = qc_road Gw_r Gw_r' + Qc_body + Qc_rest

* the vehicle block is the nominal model's ``A`` (:func:`~ecu.nominal.nominal_model`);
* the biases are random walks of intensity ``bias_walk^2``;
* the road is one first-order state per wheel of the :class:`~ecu.road_models.RoadModel`
  (:func:`~ecu.road_models.road_blocks`: displacement or velocity kind);
* ``Qc_body``: a white model error on the body's heave and pitch accelerations (``psd``, ``psd/(lf lr)``),
  the part the adaptation scales with the body channels; ``Qc_rest``: on the wheels and the biases.

Discrete (exact ZOH for ``F``, ``B``; Van Loan 1978 for ``Q``, :func:`~ecu.sensor_model.van_loan`)::

    x_{k+1} = F x_k + B u_k + w_k,    Q = Q_road s_road + Q_body s_body + Q_rest
    z_k     = H x_k + D u_{k-1} + v_k

``Q`` is linear in ``Qc``, so the parts are discretised once and the adaptation's scales
(:mod:`ecu.adaptive`) make a new ``Q`` as a sum, not a new matrix exponential.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .nominal import N_BIAS, N_STATES, N_VEHICLE, Calibration, EstState, NominalModel, nominal_model
from .road_models import RoadModel, road_blocks
from .sensor_model import SensorNoise, van_loan

#: the road states' slice of the state vector
ROAD = slice(N_VEHICLE + N_BIAS, N_STATES)
#: the prior variances of the vehicle states: deflections (m^2) and velocities ((m/s)^2, (rad/s)^2)
P0_VEHICLE = (1e-4, 1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2, 1e-2)


@dataclass(frozen=True)
class Process:
    """The discrete model: ``F``, ``B``, ``H`` and ``Q``'s parts ``road``, ``body``, ``rest``, the
    prior covariance ``P0`` and the nominal model it came from."""

    F: np.ndarray
    B: np.ndarray
    H: np.ndarray
    Q_parts: dict[str, np.ndarray]
    P0: np.ndarray
    model: NominalModel

    def Q(self, road: float = 1.0, body: float = 1.0) -> np.ndarray:
        """``Q = Q_road road + Q_body body + Q_rest``."""
        p = self.Q_parts
        return p["road"] * road + p["body"] * body + p["rest"]


def build_process(cal: Calibration, dt: float, noise: SensorNoise, road: RoadModel,
                  accel_model_psd: float) -> Process:
    """The discrete model of the module docstring at step ``dt``."""
    from scipy.linalg import expm

    m = nominal_model(cal)
    n = N_STATES
    A = np.zeros((n, n))
    A[:N_VEHICLE, :N_VEHICLE] = m.A
    Gw = np.zeros((n, 2))
    A[ROAD, ROAD], A[:N_VEHICLE, ROAD], Gw[:N_VEHICLE], Gw[ROAD] = road_blocks(road, m.G)
    qc_body, qc_rest = np.zeros((n, n)), np.zeros((n, n))
    qc_body[EstState.HEAVE_VEL, EstState.HEAVE_VEL] = accel_model_psd
    qc_body[EstState.PITCH_RATE, EstState.PITCH_RATE] = accel_model_psd / (cal.lf * cal.lr)
    for i in (EstState.WHEEL_VEL_F, EstState.WHEEL_VEL_R):
        qc_rest[i, i] = accel_model_psd
    for i in range(N_VEHICLE, N_VEHICLE + N_BIAS):
        qc_rest[i, i] = noise.bias_walk ** 2
    F, q_road = van_loan(A, road.qc * (Gw @ Gw.T), dt)
    parts = {"road": q_road, "body": van_loan(A, qc_body, dt)[1], "rest": van_loan(A, qc_rest, dt)[1]}
    # input matrix by ZOH of [A B; 0 0]
    Mb = np.zeros((N_VEHICLE + 2, N_VEHICLE + 2))
    Mb[:N_VEHICLE, :N_VEHICLE] = m.A
    Mb[:N_VEHICLE, N_VEHICLE:] = m.B
    B = np.zeros((n, 2))
    B[:N_VEHICLE] = expm(Mb * dt)[:N_VEHICLE, N_VEHICLE:]
    H = np.zeros((4, n))
    H[:, :N_VEHICLE] = m.C_acc
    H[:, N_VEHICLE:N_VEHICLE + N_BIAS] = np.eye(N_BIAS)  # measured = true + bias
    P0 = np.zeros(n)
    P0[:N_VEHICLE] = P0_VEHICLE
    P0[N_VEHICLE:N_VEHICLE + N_BIAS] = noise.bias_std ** 2
    P0[ROAD] = road.std ** 2
    return Process(F, B, H, parts, np.diag(P0), m)
