"""Linear state-space models of the quarter car and the half car.

Both models are built by one free-body derivation (``_build``), written out here
once; the paper's printed half-car equations (eq. 35-65) contain typos and are
not transcribed.

Body generalised coordinates ``q_b``: heave ``z`` (quarter car: ``zs``) and, for
the half car, pitch ``theta``.  Corner ``i`` sits at ``z_i = J_i q_b`` with
``J_front = [1, -lf]`` and ``J_rear = [1, +lr]`` (positive pitch is nose-down).

For each corner, with suspension deflection ``s_i = z_i - zu_i`` and tyre
deflection ``t_i = zu_i - zr_i``, the suspension force (extension positive) is
``F_i = ks_i s_i + bs_i s_i'`` and the actuator force ``u_i`` pushes the body up
and the wheel down::

    M_b q_b''  = sum_i J_i^T (-F_i + u_i)          (body: heave and pitch)
    mt_i zu_i'' = F_i - kt_i t_i - u_i              (wheel i)
    s_i' = J_i q_b' - zu_i'
    t_i' = zu_i' - zr_i'                            (road velocity input)

State vector (all relative or velocity states, so that the model is driven by the
road *velocity* exactly like the paper's quarter car, eq. 8-9 and 17-19):

* quarter car, in the paper's order: ``[zs-zu, zs', zu-zr, zu']``
  (``B = [0, 1/ms, 0, -1/mt]``, ``L = [0, 0, -1, 0]``);
* half car: ``[s_f, s_r, t_f, t_r, z', theta', zu_f', zu_r']``.

Gravity is left out of the dynamics (states are measured from static
equilibrium); :meth:`LinearModel.static_state` gives the static deflections.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from .params import GRAVITY, HalfCarParams, QuarterCarParams


class QuarterState(IntEnum):
    """Quarter-car state layout, as in the paper (eq. 22-25)."""

    SUSP_DEFL = 0  # x1 = zs - zu, m
    BODY_VEL = 1  # x2 = zs', m/s
    TIRE_DEFL = 2  # x3 = zu - zr, m
    WHEEL_VEL = 3  # x4 = zu', m/s


class HalfState(IntEnum):
    """Half-car state layout."""

    SUSP_DEFL_F = 0  # z1 - zu1, m
    SUSP_DEFL_R = 1  # z2 - zu2, m
    TIRE_DEFL_F = 2  # zu1 - zr1, m
    TIRE_DEFL_R = 3  # zu2 - zr2, m
    HEAVE_VEL = 4  # z', m/s
    PITCH_RATE = 5  # theta', rad/s (positive nose-down)
    WHEEL_VEL_F = 6  # zu1', m/s
    WHEEL_VEL_R = 7  # zu2', m/s


@dataclass(frozen=True)
class Output:
    """A linear output ``y = C x + Du u + Dr w`` (u: actuator forces, w: road velocities)."""

    C: np.ndarray
    Du: np.ndarray
    Dr: np.ndarray
    unit: str


@dataclass(frozen=True)
class LinearModel:
    """``x' = A x + Bu u + Br w`` with named outputs.

    ``u`` are the actuator forces per corner (N, up on the body), ``w`` the road
    velocities under each wheel (m/s).  ``corners`` names the corners
    (``('front', 'rear')`` or ``('wheel',)``).
    """

    name: str
    A: np.ndarray
    Bu: np.ndarray
    Br: np.ndarray
    state_names: tuple[str, ...]
    corners: tuple[str, ...]
    outputs: dict[str, Output]
    static_loads: np.ndarray  # static tyre load per wheel, N
    gravity: np.ndarray  # x' contribution of gravity, for static_state()
    corner_lever: tuple[float, ...] = field(default=())  # J_i[1]: -lf, +lr (half car)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_corners(self) -> int:
        return len(self.corners)

    def output(self, name: str) -> Output:
        try:
            return self.outputs[name]
        except KeyError:
            raise KeyError(f"unknown output {name!r}; choose from {sorted(self.outputs)}") from None

    def static_state(self) -> np.ndarray:
        """Static deflections under gravity: the ``x`` with ``A x + gravity = 0``."""
        return np.linalg.solve(self.A, -self.gravity)

    def eigenvalues(self, K: np.ndarray | None = None) -> np.ndarray:
        """Continuous-time eigenvalues of ``A`` (or of ``A + Bu K`` with feedback ``u = K x``)."""
        A = self.A if K is None else self.A + self.Bu @ K
        return np.linalg.eigvals(A)


def _build(
    name: str,
    body_mass: np.ndarray,
    levers: list[np.ndarray],
    ks: list[float],
    bs: list[float],
    kt: list[float],
    mt: list[float],
    corners: tuple[str, ...],
    body_dof_names: tuple[str, ...],
) -> LinearModel:
    """Assemble the state space from the free-body equations in the module docstring.

    Internal layout: ``[s_1..s_n, t_1..t_n, qb'_1..qb'_m, zu'_1..zu'_n]``.
    """
    n = len(levers)
    m = body_mass.shape[0]
    J = np.vstack(levers)  # (n, m): z_i = J q_b
    S, T, VB, VU = 0, n, 2 * n, 2 * n + m
    nx = 2 * n + m + n
    Mb_inv = np.linalg.inv(body_mass)

    # Suspension force F = Fx @ x (the bs * s' part through the velocities)
    Fx = np.zeros((n, nx))
    for i in range(n):
        Fx[i, S + i] = ks[i]
        Fx[i, VB:VB + m] = bs[i] * J[i]
        Fx[i, VU + i] = -bs[i]

    A = np.zeros((nx, nx))
    Bu = np.zeros((nx, n))
    Br = np.zeros((nx, n))
    for i in range(n):
        A[S + i, VB:VB + m] = J[i]  # s_i' = J_i q_b' - zu_i'
        A[S + i, VU + i] = -1.0
        A[T + i, VU + i] = 1.0  # t_i' = zu_i' - zr_i'
        Br[T + i, i] = -1.0
        # mt_i zu_i'' = F_i - kt_i t_i - u_i
        A[VU + i] = Fx[i] / mt[i]
        A[VU + i, T + i] -= kt[i] / mt[i]
        Bu[VU + i, i] = -1.0 / mt[i]
    # M_b q_b'' = sum_i J_i^T (-F_i + u_i)
    A[VB:VB + m] = -Mb_inv @ J.T @ Fx
    Bu[VB:VB + m] = Mb_inv @ J.T

    gravity = np.zeros(nx)
    gravity[VB] = -GRAVITY
    gravity[VU:VU + n] = -GRAVITY

    def row(index: int) -> np.ndarray:
        r = np.zeros(nx)
        r[index] = 1.0
        return r

    zeros_u = np.zeros(n)
    zeros_w = np.zeros(n)
    outputs: dict[str, Output] = {}
    acc_b = (A[VB:VB + m], Bu[VB:VB + m])  # q_b'' rows
    outputs["body_accel"] = Output(acc_b[0][0], acc_b[1][0], zeros_w, "m/s^2")
    if m > 1:
        outputs["pitch_accel"] = Output(acc_b[0][1], acc_b[1][1], zeros_w, "rad/s^2")
        outputs["pitch_rate"] = Output(row(VB + 1), zeros_u, zeros_w, "rad/s")
    for i, c in enumerate(corners):
        outputs[f"body_accel_{c}"] = Output(J[i] @ acc_b[0], J[i] @ acc_b[1], zeros_w, "m/s^2")
        outputs[f"wheel_accel_{c}"] = Output(A[VU + i], Bu[VU + i], zeros_w, "m/s^2")
        outputs[f"tire_deflection_{c}"] = Output(row(T + i), zeros_u, zeros_w, "m")
        outputs[f"tire_load_{c}"] = Output(-kt[i] * row(T + i), zeros_u, zeros_w, "N")
        outputs[f"susp_deflection_{c}"] = Output(row(S + i), zeros_u, zeros_w, "m")
        vb = np.zeros(nx)
        vb[VB:VB + m] = J[i]
        outputs[f"body_vel_{c}"] = Output(vb, zeros_u, zeros_w, "m/s")
        outputs[f"wheel_vel_{c}"] = Output(row(VU + i), zeros_u, zeros_w, "m/s")
        dr = np.zeros(n)
        dr[i] = -1.0
        outputs[f"tire_deflection_rate_{c}"] = Output(row(VU + i), zeros_u, dr, "m/s")
        outputs[f"susp_deflection_rate_{c}"] = Output(vb - row(VU + i), zeros_u, zeros_w, "m/s")

    names = (
        [f"susp_defl_{c}" for c in corners]
        + [f"tire_defl_{c}" for c in corners]
        + [f"{d}_vel" for d in body_dof_names]
        + [f"wheel_vel_{c}" for c in corners]
    )
    # static tyre loads: the body weight split by the levers (J^T f = [ms g, 0]), plus the wheel's own
    spring_loads = np.linalg.solve(J.T, body_mass[:, 0] * GRAVITY)
    loads = spring_loads + np.asarray(mt) * GRAVITY
    return LinearModel(
        name=name, A=A, Bu=Bu, Br=Br, state_names=tuple(names), corners=corners,
        outputs=outputs, static_loads=loads, gravity=gravity,
        corner_lever=tuple(float(j[-1]) for j in J) if m > 1 else (0.0,),
    )


def _permute(model: LinearModel, order: list[int]) -> LinearModel:
    """Reorder the states of ``model`` (``order[k]`` = old index of new state ``k``)."""
    P = np.eye(model.n_states)[order]  # x_new = P x_old
    outs = {k: Output(o.C[order], o.Du, o.Dr, o.unit) for k, o in model.outputs.items()}
    return LinearModel(
        name=model.name, A=P @ model.A @ P.T, Bu=P @ model.Bu, Br=P @ model.Br,
        state_names=tuple(model.state_names[i] for i in order), corners=model.corners,
        outputs=outs, static_loads=model.static_loads, gravity=P @ model.gravity,
        corner_lever=model.corner_lever,
    )


def quarter_car(p: QuarterCarParams, name: str = "quarter") -> LinearModel:
    """The paper's quarter car, states ``[zs-zu, zs', zu-zr, zu']`` (eq. 17, 19, 9)."""
    model = _build(
        name, np.array([[p.ms]]), [np.array([1.0])], [p.ks], [p.bs], [p.kt], [p.mt],
        ("wheel",), ("body",),
    )
    # internal [s, t, vb, vu] -> paper [s, vb, t, vu]
    return _permute(model, [0, 2, 1, 3])


def half_car(p: HalfCarParams, name: str = "half") -> LinearModel:
    """Half car (heave, pitch, two wheels), states as :class:`HalfState`."""
    return _build(
        name,
        np.diag([p.ms, p.pitch_inertia]),
        [np.array([1.0, -p.lf]), np.array([1.0, p.lr])],
        [p.ks_f, p.ks_r], [p.bs_f, p.bs_r], [p.kt_f, p.kt_r], [p.mt_f, p.mt_r],
        ("front", "rear"), ("heave", "pitch"),
    )


def build_model(params: QuarterCarParams | HalfCarParams, name: str | None = None) -> LinearModel:
    if isinstance(params, QuarterCarParams):
        return quarter_car(params, name or "quarter")
    return half_car(params, name or "half")
