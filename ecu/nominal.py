"""The ECU's own nominal model of the half car.

Real controller firmware knows the vehicle only through calibration data, never
through the simulator's code, so this module re-states the half car for the ECU
(it must not import ``plant``).  The equations are the same free-body balance::

    ms z''      = sum_i (-F_i + u_i)
    I  theta''  = sum_i a_i (-F_i + u_i)            a_front = -lf, a_rear = +lr
    mt_i zu_i'' = F_i - kt_i t_i - u_i
    F_i = ks_i s_i + bs_i s_i',   s_i = z + a_i theta - zu_i,   t_i = zu_i - zr_i

with the state ``[s_f, s_r, t_f, t_r, z', theta', zu_f', zu_r']`` (relative
deflections and absolute velocities, which are observable from accelerometers;
absolute positions are not).  The calibration defaults are the paper's in-wheel
motor half car; any of them can be changed to study model mismatch.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class EstState(IntEnum):
    """Estimator state layout: the vehicle states, one bias per accelerometer, the road heights."""

    SUSP_DEFL_F = 0
    SUSP_DEFL_R = 1
    TIRE_DEFL_F = 2
    TIRE_DEFL_R = 3
    HEAVE_VEL = 4
    PITCH_RATE = 5
    WHEEL_VEL_F = 6
    WHEEL_VEL_R = 7
    BIAS_BODY_F = 8
    BIAS_BODY_R = 9
    BIAS_WHEEL_F = 10
    BIAS_WHEEL_R = 11
    ROAD_F = 12  # road height under the front wheel (Gauss-Markov model of the road)
    ROAD_R = 13


N_VEHICLE = 8
N_BIAS = 4
N_STATES = 14


@dataclass(frozen=True, slots=True)
class Calibration:
    """The ECU's calibration of the vehicle (SI units), front/rear per axle."""

    ms: float = 1200.0
    inertia: float | None = None  # default ms * lf * lr, as the plant's default
    lf: float = 1.1
    lr: float = 1.3
    mt_f: float = 85.0
    mt_r: float = 85.0
    ks_f: float = 16000.0
    ks_r: float = 16000.0
    bs_f: float = 1000.0
    bs_r: float = 1000.0
    kt_f: float = 160000.0
    kt_r: float = 160000.0

    @property
    def pitch_inertia(self) -> float:
        return self.ms * self.lf * self.lr if self.inertia is None else self.inertia


@dataclass(frozen=True)
class NominalModel:
    """Continuous model ``x' = A x + B u + G w`` and the accelerometer outputs.

    ``u`` actuator forces (front, rear), ``w`` road velocities (front, rear).
    ``C_acc, D_acc``: ``[body_f, body_r, wheel_f, wheel_r]`` accelerations
    ``= C_acc x + D_acc u``.  ``C_defl``: suspension deflections (ride height sensors).
    ``C_body_vel``, ``C_wheel_vel``: corner velocities, ``C_tire``: tyre deflections.
    """

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    C_acc: np.ndarray
    D_acc: np.ndarray
    C_defl: np.ndarray
    C_body_vel: np.ndarray
    C_wheel_vel: np.ndarray
    C_tire: np.ndarray


def nominal_model(cal: Calibration) -> NominalModel:
    a = np.array([-cal.lf, cal.lr])
    ks = np.array([cal.ks_f, cal.ks_r])
    bs = np.array([cal.bs_f, cal.bs_r])
    kt = np.array([cal.kt_f, cal.kt_r])
    mt = np.array([cal.mt_f, cal.mt_r])
    VZ, VT = 4, 5
    A = np.zeros((8, 8))
    B = np.zeros((8, 2))
    G = np.zeros((8, 2))
    Fx = np.zeros((2, 8))  # suspension force rows
    for i in range(2):
        s, t, vu = i, 2 + i, 6 + i
        A[s, VZ], A[s, VT], A[s, vu] = 1.0, a[i], -1.0  # s' = z' + a theta' - zu'
        A[t, vu] = 1.0  # t' = zu' - zr'
        G[t, i] = -1.0
        Fx[i, s] = ks[i]
        Fx[i, VZ], Fx[i, VT], Fx[i, vu] = bs[i], bs[i] * a[i], -bs[i]
        A[vu] = Fx[i] / mt[i]
        A[vu, t] -= kt[i] / mt[i]
        B[vu, i] = -1.0 / mt[i]
    Jt = np.vstack([np.ones(2), a])  # (2 dof, 2 corners)
    Minv = np.diag([1.0 / cal.ms, 1.0 / cal.pitch_inertia])
    A[VZ:VT + 1] = -Minv @ Jt @ Fx
    B[VZ:VT + 1] = Minv @ Jt
    J = Jt.T  # (corners, dof)
    acc_body = J @ A[VZ:VT + 1]
    acc_body_u = J @ B[VZ:VT + 1]
    C_acc = np.vstack([acc_body, A[6:8]])
    D_acc = np.vstack([acc_body_u, B[6:8]])
    C_defl = np.zeros((2, 8))
    C_defl[0, 0] = C_defl[1, 1] = 1.0
    C_body_vel = np.zeros((2, 8))
    C_body_vel[:, VZ:VT + 1] = J
    C_wheel_vel = np.zeros((2, 8))
    C_wheel_vel[0, 6] = C_wheel_vel[1, 7] = 1.0
    C_tire = np.zeros((2, 8))
    C_tire[0, 2] = C_tire[1, 3] = 1.0
    return NominalModel(A, B, G, C_acc, D_acc, C_defl, C_body_vel, C_wheel_vel, C_tire)
