"""Offline closed loop with ideal state feedback, sampled at the control rate.

This is the reference the HIL loop is compared with: the plant's model closed by
an ECU control law fed the *true* state (it lives in ``hil_suspension.sim`` because
it joins ``plant`` and ``ecu``, which never import each other).  Its default step is
the DBC's sensor cycle time (:func:`contract_dt`), the rate the ECU runs at on the bus.

The controller samples the true state at ``t_k = k dt``, computes the force demand
``u_k = law(x_k, w_k)`` and holds it over the step (what a digital ECU does);
the plant is advanced by its exact ZOH discretisation::

    x_{k+1} = Phi x_k + Gamma_u u_k + Gamma_r w_k,     w_k = (zr_{k+1} - zr_k) / dt

For a linear law without clipping, ``u_k = K x_k + Kr w_k`` and the loop is the
LTI system ``x_{k+1} = (Phi + Gamma_u K) x_k + (Gamma_r + Gamma_u Kr) w_k``.  It is
solved in modal coordinates ``x = V z`` with one first-order recursion per mode
(``scipy.signal.lfilter``), which is exact and about a thousand times faster than
stepping; the outputs come straight from the modal states, chunk by chunk
(:data:`MODAL_CHUNK` samples), without forming the state history.  Nonlinear laws (semi-active, saturated, user laws) and force limits are
stepped one sample at a time.

Every loop carries its stability: the eigenvalues of the continuous-time closed
loop and the spectral radius of the sampled one.  :func:`simulate` refuses an
unstable loop (:class:`UnstableError`) unless asked to go on.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.signal import lfilter

from hil_suspension.dbc.contract import Contract
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import ConfigError, check_int, check_number
from hil_suspension.ecu.laws import CornerEstimate, Law, describe_law, linear_gains

from hil_suspension.plant.actuator import ActuatedModel, Actuator, augment
from hil_suspension.plant.discrete import zoh
from hil_suspension.plant.model import LinearModel

#: Largest eigenvector condition number for which the modal solution is used.
MODAL_CONDITION_LIMIT = 1e8

#: The DBC message whose cycle time is the control and simulation step.
STEP_MESSAGE = "SENS_FRONT"


@functools.lru_cache(maxsize=8)
def contract_dt(dbc: str | Path | None = None) -> float:
    """The control and simulation step, s: the cycle time of the sensor frame ``SENS_FRONT``
    in the packaged DBC (``dbc=None``, 1 ms) or in the DBC at ``dbc``."""
    return Contract.load(dbc).cycle_time_s(STEP_MESSAGE)


def check_run(duration: Any, dt: Any = None, *, speed: Any = 20.0, seed: Any = 0) -> tuple[float, float, float, int]:
    """``(duration, dt, speed, seed)`` of an offline run, checked; ``dt=None`` is :func:`contract_dt`.

    Raises :class:`hil_suspension.dbc.values.ConfigError` (one line naming the value) for a
    non-finite or non-positive duration, step or speed, a duration shorter than one step or a
    negative seed.
    """
    step = contract_dt() if dt is None else check_number(dt, "dt", unit="s", positive=True)
    seconds = check_number(duration, "duration", unit="s", positive=True)
    if round(seconds / step) < 1:
        raise ConfigError(f"duration {duration!r} s is shorter than one step of {step!r} s")
    return (seconds, step, check_number(speed, "speed", unit="m/s", positive=True),
            check_int(seed, "seed", low=0))


class UnstableError(HilError, RuntimeError):
    """The closed loop is unstable: its response grows without bound."""


@dataclass(frozen=True)
class Stability:
    """Eigen-analysis of a closed loop.

    ``stable`` is true when the sampled loop's spectral radius is below one and the
    continuous-time loop (feedback applied continuously) has no eigenvalue with a
    non-negative real part.  For a nonlinear law it describes the linear part.
    """

    stable: bool
    eigenvalues: np.ndarray
    spectral_radius: float
    linear: bool

    @property
    def max_real_part(self) -> float:
        return float(np.max(self.eigenvalues.real))

    def modes(self) -> list[dict[str, float]]:
        """Natural frequency (Hz) and damping ratio of each oscillatory or real mode."""
        out = []
        for lam in self.eigenvalues:
            if lam.imag < 0:
                continue
            wn = abs(lam)
            out.append({
                "freq_hz": float(wn / (2 * np.pi)),
                "damping": float(-lam.real / wn) if wn > 0 else 0.0,
                "real": float(lam.real),
                "imag": float(lam.imag),
            })
        return sorted(out, key=lambda m: m["freq_hz"])

    def to_dict(self) -> dict[str, Any]:
        return {
            "stable": bool(self.stable),
            "linear_analysis": self.linear,
            "max_real_part": self.max_real_part,
            "spectral_radius": float(self.spectral_radius),
            "modes": self.modes(),
        }

    def describe(self) -> str:
        verdict = "stable" if self.stable else "UNSTABLE"
        return (f"{verdict}: max Re(lambda) = {self.max_real_part:.4g} 1/s, "
                f"sampled spectral radius = {self.spectral_radius:.6f}")


def feature_matrices(plant: ActuatedModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows giving the law's inputs from the full state: body velocity, wheel velocity
    (each ``(n_corners, n_states)``) and the road-velocity term of the tyre
    deflection rate (``(n_corners, n_wheels)``)."""
    corners = plant.vehicle.corners
    Cb = np.vstack([plant.outputs[f"body_vel_{c}"].C for c in corners])
    Cw = np.vstack([plant.outputs[f"wheel_vel_{c}"].C for c in corners])
    Dt = np.vstack([plant.outputs[f"tire_deflection_rate_{c}"].Dr for c in corners])
    return Cb, Cw, Dt


@dataclass(frozen=True)
class ClosedLoop:
    """A vehicle, its actuators and a law, sampled at ``dt``."""

    plant: ActuatedModel
    law: Law
    dt: float
    Phi: np.ndarray
    Gamma_u: np.ndarray
    Gamma_r: np.ndarray
    K: np.ndarray | None  # u = K x + Kr w for a linear law
    Kr: np.ndarray | None
    stability: Stability

    @property
    def vehicle(self) -> LinearModel:
        return self.plant.vehicle

    @property
    def is_linear(self) -> bool:
        return self.K is not None and self.plant.actuator.limit is None


def feedback_matrices(plant: ActuatedModel, gains: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """``K, Kr`` with ``u = K x + Kr w`` for ``F = g_b zs' + g_w zu' + g_t (zu' - zr')``."""
    g_body, g_wheel, g_tire = gains
    Cb, Cw, Dt = feature_matrices(plant)
    return g_body * Cb + (g_wheel + g_tire) * Cw, g_tire * Dt


def close_loop(model: LinearModel, law: Law, dt: float, actuator: Actuator | None = None) -> ClosedLoop:
    """Discretise ``model`` with its actuators and analyse the loop closed by ``law``."""
    if not dt > 0:
        raise HilError(f"time step must be > 0 s, got {dt!r}")
    plant = augment(model, actuator or Actuator())
    B = np.hstack([plant.Bc, plant.Br])
    Phi, Gamma = zoh(plant.A, B, dt)
    nc = model.n_corners
    Gamma_u, Gamma_r = Gamma[:, :nc], Gamma[:, nc:]
    gains = linear_gains(law)
    K = Kr = None
    if gains is not None:
        K, Kr = feedback_matrices(plant, gains)
    # stability of the linear part (the open loop for a law we cannot linearise)
    Kl = K if K is not None else np.zeros((nc, plant.n_states))
    eig_c = np.linalg.eigvals(plant.A + plant.Bc @ Kl)
    rho = float(np.max(np.abs(np.linalg.eigvals(Phi + Gamma_u @ Kl))))
    stable = bool(rho < 1.0 and np.max(eig_c.real) < 0.0)
    stability = Stability(stable, eig_c, rho, linear=gains is not None)
    return ClosedLoop(plant, law, dt, Phi, Gamma_u, Gamma_r, K, Kr, stability)


@dataclass
class SimResult:
    """Sampled outputs of a run: ``outputs[name][k]`` at ``t[k] = k dt``, ``k < n``."""

    dt: float
    t: np.ndarray
    outputs: dict[str, np.ndarray]
    forces: np.ndarray  # delivered actuator force per corner, (n_corners, n)
    corners: tuple[str, ...]
    static_loads: np.ndarray
    stability: Stability
    law: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.outputs[name]
        except KeyError:
            raise KeyError(f"output {name!r} was not recorded; have {sorted(self.outputs)}") from None


def road_velocity(zr: np.ndarray, dt: float) -> np.ndarray:
    """Road velocity held over each step: ``(zr[:, k+1] - zr[:, k]) / dt``."""
    zr = np.atleast_2d(np.asarray(zr, dtype=float))
    return np.diff(zr, axis=1) / dt


#: samples per chunk of the modal single run: its modal states and outputs stay in the cache
MODAL_CHUNK = 4096


def _modal_outputs(A: np.ndarray, B: np.ndarray, Cx: np.ndarray, Dw: np.ndarray, W: np.ndarray,
                   chunk: int) -> np.ndarray | None:
    """Rows ``Cx x_k + Dw w_k`` (k < N) of ``x_{k+1} = A x_k + B w_k``, ``x_0 = 0``, solved per mode
    chunk by chunk (each mode's state carried across chunks) without forming the state history.

    Returns ``None`` when ``A`` is too close to defective for the modal form.
    """
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > MODAL_CONDITION_LIMIT:
        return None
    # A is real: complex modes come in conjugate pairs (LAPACK returns conjugate
    # eigenvectors), so one of each pair is solved and counted twice.
    keep = lam.imag >= -1e-12 * np.maximum(np.abs(lam), 1.0)
    weight = np.where(np.abs(lam.imag) > 1e-12 * np.maximum(np.abs(lam), 1.0), 2.0, 1.0)[keep]
    lam_k = lam[keep]
    Bm = np.linalg.solve(V, B)[keep]  # modal input rows
    Cm = Cx @ (V[:, keep] * weight)  # y = Re(Cm z) + Dw w
    # Re(Cm z) as one real product over [Re z_0, Im z_0, Re z_1, ...], the complex states' memory
    Ci = np.empty((Cx.shape[0], 2 * lam_k.size))
    Ci[:, 0::2], Ci[:, 1::2] = Cm.real, -Cm.imag
    N = W.shape[1]
    Y = np.empty((Cx.shape[0], N))
    z = np.zeros(lam_k.size, dtype=complex)  # modal state at the chunk's first sample
    Zt = np.empty((min(chunk, N), lam_k.size), dtype=complex)  # a chunk of modal states, time first
    for k0 in range(0, N, chunk):
        L = min(chunk, N - k0)
        Wc = W[:, k0:k0 + L]
        drive = Bm @ Wc
        Zt[0] = z
        for i, li in enumerate(lam_k):
            # z_{k+1} = lam z_k + d_k: y[j] = d[j] + lam y[j-1] with y[-1] = z_k0 gives y[j] = z_{k0+j+1}
            nxt = lfilter([1.0], [1.0, -li], drive[i, :L], zi=[li * z[i]])[0]
            Zt[1:L, i] = nxt[:L - 1]
            z[i] = nxt[L - 1]
        Y[:, k0:k0 + L] = Ci @ Zt[:L].view(float).T + Dw @ Wc
    return Y


def _stepped(loop: ClosedLoop, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States and commands by stepping the (possibly nonlinear) loop one sample at a time."""
    n, N = loop.plant.n_states, W.shape[1]
    Cb, Cw, Dt = feature_matrices(loop.plant)
    X = np.zeros((n, N))
    U = np.zeros((loop.vehicle.n_corners, N))
    x = np.zeros(n)
    clip = loop.plant.actuator.clip
    for k in range(N):
        X[:, k] = x
        w = W[:, k]
        wheel = Cw @ x
        est = CornerEstimate(Cb @ x, wheel, wheel + Dt @ w)
        u = clip(np.asarray(loop.law(est), dtype=float))
        U[:, k] = u
        x = loop.Phi @ x + loop.Gamma_u @ u + loop.Gamma_r @ w
        if not np.all(np.isfinite(x)):
            raise UnstableError(f"state became non-finite at t = {k * loop.dt:.3f} s")
    return X, U


DEFAULT_OUTPUTS = ("body_accel", "pitch_accel")


def default_outputs(model: LinearModel) -> list[str]:
    names = [n for n in DEFAULT_OUTPUTS if n in model.outputs]
    for c in model.corners:
        names += [f"body_accel_{c}", f"tire_deflection_{c}", f"tire_load_{c}",
                  f"susp_deflection_{c}", f"wheel_accel_{c}"]
    return names


def simulate(
    loop: ClosedLoop,
    zr: np.ndarray,
    outputs: Sequence[str] | None = None,
    *,
    allow_unstable: bool = False,
) -> SimResult:
    """Run ``loop`` on the road profiles ``zr`` (``(n_wheels, N+1)`` displacements, m).

    Returns ``N`` samples of each output.  Raises :class:`UnstableError` for an
    unstable loop unless ``allow_unstable``.
    """
    if not loop.stability.stable and not allow_unstable:
        raise UnstableError(f"closed loop is unstable ({loop.stability.describe()}); not simulated")
    W = road_velocity(zr, loop.dt)
    nw = loop.vehicle.Br.shape[1]
    if W.shape[0] != nw:
        raise HilError(f"road profiles: expected {nw} wheel(s), got {W.shape[0]}")
    names = list(outputs) if outputs is not None else default_outputs(loop.vehicle)
    plant = loop.plant
    outs = [plant.outputs[name] if name in plant.outputs else loop.vehicle.output(name) for name in names]
    C, Du, Dr = (np.vstack([getattr(o, m) for o in outs]) if outs else np.zeros((0, n_))
                 for m, n_ in (("C", plant.n_states), ("Du", loop.vehicle.n_corners), ("Dr", nw)))
    Y = None
    if loop.is_linear and loop.K is not None and loop.Kr is not None:
        # outputs and delivered forces straight from the modal states: with u = K x + Kr w,
        # y = (C + Du K) x + (Dr + Du Kr) w and f = (force_C + force_D K) x + force_D Kr w
        Cx = np.vstack([C + Du @ loop.K, plant.force_C + plant.force_D @ loop.K])
        Dw = np.vstack([Dr + Du @ loop.Kr, plant.force_D @ loop.Kr])
        Y = _modal_outputs(loop.Phi + loop.Gamma_u @ loop.K, loop.Gamma_r + loop.Gamma_u @ loop.Kr, Cx, Dw, W,
                           MODAL_CHUNK)
    if Y is not None:
        Y, forces = Y[:len(names)], Y[len(names):]
    else:
        X, U = _stepped(loop, W)
        Y = C @ X + Du @ U + Dr @ W  # all outputs in three matrix products
        forces = plant.force_C @ X + plant.force_D @ U
    ys = dict(zip(names, Y))
    N = W.shape[1]
    return SimResult(
        dt=loop.dt, t=np.arange(N) * loop.dt, outputs=ys, forces=forces,
        corners=loop.vehicle.corners, static_loads=loop.vehicle.static_loads,
        stability=loop.stability, law=describe_law(loop.law),
    )


def road_delays(params: Any, speed: float) -> np.ndarray:
    """Delay of each wheel behind the front one: ``[0]`` or ``[0, (lf + lr) / v]``."""
    from hil_suspension.plant.road import wheel_delays

    wheelbase = getattr(params, "wheelbase", None)
    return wheel_delays(wheelbase, speed, 2) if wheelbase is not None else np.zeros(1)


@dataclass
class OfflineRun:
    """One offline scenario: the loop, its road, the sampled result and its metrics."""

    loop: ClosedLoop
    zr: np.ndarray
    result: SimResult | None
    metrics: dict[str, float] | None

    @property
    def stable(self) -> bool:
        return self.loop.stability.stable


def run_offline(
    params: Any,
    law: Law,
    road: Any,
    duration: float,
    dt: float | None = None,
    actuator: Actuator | None = None,
    outputs: Sequence[str] | None = None,
    settle: float = 0.0,
) -> OfflineRun:
    """Simulate ``params`` (quarter or half car) closed by ``law`` on ``road`` for ``duration`` s,
    sampled at ``dt`` (default :func:`contract_dt`, the DBC's sensor cycle time).

    An unstable loop is not simulated: the run comes back with ``result`` and
    ``metrics`` set to ``None`` and its stability report.
    """
    from hil_suspension.plant.metrics import vehicle_metrics
    from hil_suspension.plant.model import build_model

    duration, dt, _, _ = check_run(duration, dt)
    model = build_model(params)
    loop = close_loop(model, law, dt, actuator)
    n = int(round(duration / dt))
    zr = road.profiles(dt, n, road_delays(params, road.speed))
    if not loop.stability.stable:
        return OfflineRun(loop, zr, None, None)
    res = simulate(loop, zr, outputs)
    metrics = vehicle_metrics(res.outputs, res.corners, res.static_loads, dt, settle)
    return OfflineRun(loop, zr, res, metrics)
