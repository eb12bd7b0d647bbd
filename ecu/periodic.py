"""The estimator's steady states (the accelerometers' DARE, and the periodic one with the ride height)
and its fused step matrices.

With the accelerometers every cycle and the ride height every ``M``-th cycle (right after that
cycle's accelerometer update), the Riccati recursion of the Kalman filter does not converge to one
gain but to a periodic solution: one prior covariance per phase of the period (Bittanti, Colaneri &
De Nicolao 1988, "The difference periodic Riccati equation for the periodic prediction problem",
IEEE TAC 33(8)). :func:`periodic_gains` finds it from the DARE of the period's lifted system: the
state at the start of a period (phase 0, the cycle with the height update) ``X = x_0``, its
successor ``x_M = F^M x_0 + T W`` (``W`` the period's process noise) and the period's measurements
``Z = C X + G W + v``, whose noise is correlated with the state's (the cross term ``T (I Q) G'``).
Its stabilising solution is the phase-0 prior; one period of the ordinary recursion from it gives
every other phase's (and, iterated until it stops changing, polishes the fixed point to rounding).

The fused matrices turn one update into one ``np.dot`` (module docstring of :mod:`ecu.estimator`):
``[accel, u_prev, x] -> [y, S^-1 y, x+, quantities(x+)]`` for the accelerometers,
``[height, x] -> [x+, quantities(x+)]`` for the ride height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: periodic steady states a filter computes per process noise ``Q`` (one per height period seen)
MAX_PATTERNS = 4


def fused_update(K: np.ndarray, SI: np.ndarray, H: np.ndarray, D: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``M`` with ``M [z, u_prev, x] = [y, S^-1 y, x + K y, rows (x + K y)]``, ``y = z - D u_prev - H x``."""
    p, n = H.shape
    M = np.zeros((2 * p + n + rows.shape[0], p + D.shape[1] + n))
    M[0:p, 0:p], M[0:p, p:p + D.shape[1]], M[0:p, p + D.shape[1]:] = np.eye(p), -D, -H
    M[p:2 * p] = SI @ M[0:p]
    M[2 * p:2 * p + n] = K @ M[0:p]
    M[2 * p:2 * p + n, p + D.shape[1]:] += np.eye(n)
    M[2 * p + n:] = rows @ M[2 * p:2 * p + n]
    return M


def fused_height(K: np.ndarray, H: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``M`` with ``M [z, x] = [x + K (z - H x), rows (x + K (z - H x))]``."""
    p, n = H.shape
    top = np.hstack([K, np.eye(n) - K @ H])
    return np.vstack([top, rows @ top])


def dare_gain(F: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """The accelerometers-only steady state: gain, posterior covariance and ``S^-1`` of the DARE's
    prior ``P = F (P - K S K') F' + Q`` (``None`` each if the DARE fails)."""
    from scipy.linalg import solve_discrete_are

    try:
        P = solve_discrete_are(F.T, H.T, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return None, None, None
    SI = np.linalg.inv(H @ P @ H.T + R)
    K = P @ H.T @ SI  # K = P H' S^-1
    return K, (np.eye(P.shape[0]) - K @ H) @ P, SI


def _update(P: np.ndarray, H: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gain, ``S^-1`` and posterior (Joseph form, as filterpy's) of one update of the prior ``P``."""
    SI = np.linalg.inv(H @ P @ H.T + R)
    K = P @ H.T @ SI
    A = np.eye(P.shape[0]) - K @ H
    return K, SI, A @ P @ A.T + K @ R @ K.T


@dataclass(frozen=True)
class PeriodicGains:
    """The periodic steady state of one period: per phase ``j`` (0: the cycle with the height update)
    the prior ``P_prior[j]``, accelerometer gain ``K[j]``, ``SI[j]``, ``1 / diag(S)`` (``inv_s[j]``),
    posterior ``P_post[j]`` and fused matrix ``M[j]``; phase 0's height gain ``Kh``, its posterior
    ``P_post_h`` and fused matrix ``Mh``; the gains' largest magnitudes."""

    period: int
    P_prior: list[np.ndarray]
    K: list[np.ndarray]
    SI: list[np.ndarray]
    inv_s: list[np.ndarray]
    P_post: list[np.ndarray]
    M: list[np.ndarray]
    Kh: np.ndarray
    P_post_h: np.ndarray
    Mh: np.ndarray
    K_scale: list[float]  # the largest magnitude of each gain (the switch's tolerance is relative to it)
    Kh_scale: float

    def point_covariance(self, phase: int, accel: bool, height: bool) -> np.ndarray:
        """The covariance at a point of phase ``phase``: before its updates, after the accelerometers'
        (``accel``), after the height's too (``height``, phase 0 only)."""
        if not accel:
            return self.P_prior[phase]
        return self.P_post_h if height and phase == 0 else self.P_post[phase]


def _period_map(P0, F, Q, H, R, Hh, Rh, period):
    """One period of the recursion from the phase-0 prior ``P0``: per-phase lists and the next ``P0``."""
    priors, gains, sis, posts = [], [], [], []
    P = P0
    Kh = Ph = None
    for j in range(period):
        K, SI, post = _update(P, H, R)
        priors.append(P), gains.append(K), sis.append(SI), posts.append(post)
        if j == 0:
            Kh, _, Ph = _update(post, Hh, Rh)
            post = Ph
        P = F @ post @ F.T + Q
        P = 0.5 * (P + P.T)
    return priors, gains, sis, posts, Kh, Ph, P


def periodic_gains(F: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray, Hh: np.ndarray, Rh: np.ndarray,
                   D: np.ndarray, rows: np.ndarray, period: int, polish: int = 3) -> PeriodicGains | None:
    """The periodic steady state (module docstring) for a height update every ``period`` cycles, with
    the fused matrices for input feed-through ``D`` and quantity rows ``rows``; ``None`` if the lifted
    DARE has no stabilising solution or the fixed point does not check (the filter then keeps its full
    recursion). ``polish``: at most that many further periods of the recursion, until ``P0`` stops
    changing (relative 1e-13)."""
    from scipy.linalg import block_diag, solve_discrete_are

    n = F.shape[0]
    powers = [np.eye(n)]
    for _ in range(period):
        powers.append(F @ powers[-1])
    p = H.shape[0]
    C = np.vstack([H, Hh] + [H @ powers[i] for i in range(1, period)])
    G = np.zeros((C.shape[0], n * period))  # the period's process noise in its measurements
    for i in range(1, period):
        r = p + Hh.shape[0] + (i - 1) * p
        for l in range(i):
            G[r:r + p, l * n:(l + 1) * n] = H @ powers[i - 1 - l]
    T = np.hstack([powers[period - 1 - l] for l in range(period)])
    QW = np.kron(np.eye(period), Q)
    Rl = G @ QW @ G.T + block_diag(R, Rh, *([R] * (period - 1)))
    try:
        P0 = solve_discrete_are(powers[period].T, C.T, T @ QW @ T.T, 0.5 * (Rl + Rl.T), s=T @ QW @ G.T)
    except (np.linalg.LinAlgError, ValueError):
        return None
    P0 = 0.5 * (P0 + P0.T)
    scale = np.max(np.abs(P0))
    for _ in range(polish + 1):
        out = _period_map(P0, F, Q, H, R, Hh, Rh, period)
        change = np.max(np.abs(out[-1] - P0)) / scale
        if not np.isfinite(change) or change > 1e-6:  # not the fixed point of the recursion
            return None
        P0 = out[-1]
        if change < 1e-13:
            break
    priors, gains, sis, posts, Kh, Ph, _ = _period_map(P0, F, Q, H, R, Hh, Rh, period)
    return PeriodicGains(
        period=period, P_prior=priors, K=gains, SI=sis, inv_s=[1.0 / np.diag(np.linalg.inv(s)) for s in sis],
        P_post=posts, M=[fused_update(K, SI, H, D, rows) for K, SI in zip(gains, sis)],
        Kh=Kh, P_post_h=Ph, Mh=fused_height(Kh, Hh, rows), K_scale=[float(np.abs(K).max()) for K in gains],
        Kh_scale=float(np.abs(Kh).max()))
