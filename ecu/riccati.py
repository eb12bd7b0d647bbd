"""The estimator's steady gains computed in small steps, so that no ECU cycle pays a whole Riccati solution.

A new road model (:mod:`ecu.adaptive`) or a new height pattern needs new steady gains: the DARE of the
accelerometers (:func:`~ecu.periodic.dare_gain`) or the periodic one of the lifted system
(:func:`~ecu.periodic.periodic_gains`). scipy's ``solve_discrete_are`` takes 16-25 ms for them on the
ECU's host, 16-25 cycles of a 1 kHz loop inside one. Here the same solutions come from the
structure-preserving doubling algorithm (SDA: Chu, Fan, Lin & Wang 2004, "Structure-preserving
algorithms for periodic discrete-time algebraic Riccati equations", Int. J. Control 77(8); Lin & Xu
2006, "Convergence analysis of structure-preserving doubling algorithms for Riccati-type matrix
equations", SIAM J. Matrix Anal. Appl. 28(1)): for the control-form DARE
``X = A' X A - A' X B (R + B' X B)^-1 B' X A + Q``, with ``A_0 = A``, ``G_0 = B R^-1 B'``,
``H_0 = Q``::

    W = I + G_k H_k
    A_{k+1} = A_k W^-1 A_k,   G_{k+1} = G_k + A_k W^-1 G_k A_k',   H_{k+1} = H_k + A_k' H_k W^-1 A_k

``H_k`` converges quadratically to ``X`` (24 iterations for the estimator's DARE, to 3e-16 relative);
the filter's prior is the solution for ``A = F'``, ``B = H'``. The lifted system's noise cross term
``s`` is removed first (``A <- A - B R^-1 s'``, ``Q <- Q - s R^-1 s'``). One iteration on the 14
states is one solve and five products, two steps (19-33 us each at load 3.3).

Each computation is a generator (pure, no clock, no thread: the caller decides how many steps a cycle
runs, here one): it yields between bounded pieces of work and returns what the one-shot function returns.
:class:`GainJob` runs one a step at a time. The solution is then polished by periods of the
ordinary recursion, a phase per step, as :func:`~ecu.periodic.periodic_gains` does.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import numpy as np

from .periodic import PeriodicGains, _update, fused_height, fused_update

#: SDA iterations at most, and the relative change of ``H_k`` that ends them
SDA_MAX = 60
SDA_TOL = 1e-14


def sda(A: np.ndarray, G: np.ndarray, H: np.ndarray) -> Generator[None, None, np.ndarray | None]:
    """The control-form DARE's stabilising solution by doubling (module docstring), one iteration in
    step; ``None`` when it does not converge or leaves the numbers."""
    n = A.shape[0]
    eye = np.eye(n)
    for _ in range(SDA_MAX):
        W = eye + G @ H
        try:
            WAG = np.linalg.solve(W, np.hstack([A, G]))  # W^-1 [A G]
        except np.linalg.LinAlgError:
            return None
        yield
        WA, WG = WAG[:, :n], WAG[:, n:]
        H_next = H + A.T @ H @ WA
        H_next = 0.5 * (H_next + H_next.T)
        scale = np.abs(H_next).max()
        if not np.isfinite(scale):
            return None
        change = np.abs(H_next - H).max() / scale if scale else 0.0
        H = H_next
        if change < SDA_TOL:
            return H
        yield
        A, G = A @ WA, G + A @ WG @ A.T
    return None


def dare_steps(F: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray) -> Generator[None, None, tuple]:
    """:func:`~ecu.periodic.dare_gain` in steps: ``(K, P_post, SI)`` of the filter's DARE, ``None``
    each when it fails. Two polishing steps of the recursion follow the doubling."""
    G0 = H.T @ np.linalg.inv(R) @ H
    yield
    P = yield from sda(F.T.copy(), G0, Q.copy())
    if P is None:
        return None, None, None
    for _ in range(2):  # P <- F (P - K S K') F' + Q, the fixed point to rounding
        yield
        K, SI, post = _update(P, H, R)
        P = F @ post @ F.T + Q
        P = 0.5 * (P + P.T)
    yield
    SI = np.linalg.inv(H @ P @ H.T + R)
    K = P @ H.T @ SI  # K = P H' S^-1
    yield
    return K, (np.eye(P.shape[0]) - K @ H) @ P, SI


def periodic_steps(F: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray, Hh: np.ndarray, Rh: np.ndarray,
                   D: np.ndarray, rows: np.ndarray, period: int,
                   polish: int = 3) -> Generator[None, None, PeriodicGains | None]:
    """:func:`~ecu.periodic.periodic_gains` in steps (the same lifted system, its DARE by doubling,
    block by block: ``Q``'s blocks are never assembled as one ``(n M) x (n M)`` matrix)."""
    n, p, ph = F.shape[0], H.shape[0], Hh.shape[0]
    powers = [np.eye(n)]
    for _ in range(period):
        powers.append(F @ powers[-1])
    yield
    HP = [H] + [H @ powers[i] for i in range(1, period)]  # H F^i
    C = np.vstack([H, Hh] + HP[1:])
    m = C.shape[0]
    yield
    # the lifted noise W = [w_0 .. w_{M-1}] (each covariance Q): x_M = F^M x_0 + sum_l F^{M-1-l} w_l, the
    # measurement of phase i >= 1 sees sum_{l<i} H F^{i-1-l} w_l; per l, its columns Gl (m x n) and Tl (n x n)
    Gl = []
    for l in range(period):
        g = np.zeros((m, n))
        for i in range(l + 1, period):
            r = p + ph + (i - 1) * p
            g[r:r + p] = HP[i - 1 - l]
        Gl.append(g)
    TQT, TQG, GQG = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, m))
    for l in range(period):
        if l % 3 == 0:
            yield
        Tl = powers[period - 1 - l]
        TQ = Tl @ Q
        TQT += TQ @ Tl.T
        TQG += TQ @ Gl[l].T
        GQG += Gl[l] @ Q @ Gl[l].T
    yield
    Rl = GQG.copy()
    Rl[0:p, 0:p] += R
    Rl[p:p + ph, p:p + ph] += Rh
    for i in range(1, period):
        r = p + ph + (i - 1) * p
        Rl[r:r + p, r:r + p] += R
    Rl = 0.5 * (Rl + Rl.T)
    yield
    try:
        Ri = np.linalg.inv(Rl)
    except np.linalg.LinAlgError:
        return None
    yield
    # the control form of the filter's lifted DARE: A = F^M', B = C', cross term s = T Q G'
    B = C.T
    A = powers[period].T - B @ Ri @ TQG.T
    yield
    Qb = TQT - TQG @ Ri @ TQG.T
    yield
    G0 = B @ Ri @ B.T
    yield
    P0 = yield from sda(A, G0, 0.5 * (Qb + Qb.T))
    if P0 is None:
        return None
    yield
    scale = np.max(np.abs(P0))
    for _ in range(polish + 1):  # periods of the recursion: a fixed point check and its polish
        P = P0
        for j in range(period):
            yield
            K, SI, post = _update(P, H, R)
            if j == 0:
                yield
                post = _update(post, Hh, Rh)[2]
            P = F @ post @ F.T + Q
            P = 0.5 * (P + P.T)
        change = np.max(np.abs(P - P0)) / scale
        if not np.isfinite(change) or change > 1e-6:  # not the fixed point of the recursion
            return None
        P0 = P
        if change < 1e-13:
            break
    priors, gains, sis, posts, inv_s, Ms, scales = [], [], [], [], [], [], []
    P, Kh, Ph = P0, None, None
    for j in range(period):  # the last period, kept: per phase its covariances, gains and fused matrices
        yield
        K, SI, post = _update(P, H, R)
        priors.append(P), gains.append(K), sis.append(SI), posts.append(post)
        inv_s.append(1.0 / np.diag(np.linalg.inv(SI)))
        yield
        Ms.append(fused_update(K, SI, H, D, rows))
        scales.append(float(np.abs(K).max()))
        if j == 0:
            yield
            Kh, _, Ph = _update(post, Hh, Rh)
            post = Ph
        P = F @ post @ F.T + Q
        P = 0.5 * (P + P.T)
    yield
    Mh = fused_height(Kh, Hh, rows)
    yield
    return PeriodicGains(period=period, P_prior=priors, K=gains, SI=sis, inv_s=inv_s, P_post=posts, M=Ms,
                         Kh=Kh, P_post_h=Ph, Mh=Mh,
                         K_scale=scales, Kh_scale=float(np.abs(Kh).max()))


class GainJob:
    """One computation of :func:`dare_steps` or :func:`periodic_steps`, run a step at a time.

    ``kind``: what it is for (the caller's label); ``key``: the caller's data kept with it;
    ``func(*args)``: the generator. :meth:`step` runs one piece and returns True once :attr:`result` is
    there. A copy (``copy.deepcopy``, pickle) makes the generator again and runs it to the same step:
    the steps are deterministic."""

    def __init__(self, kind: str, key: Any, func: Any, *args: Any) -> None:
        self.kind, self.key, self.func, self.args = kind, key, func, args
        self._steps = func(*args)
        self.done = False
        self.result: Any = None
        self.steps = 0

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_steps"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._steps = self.func(*self.args)
        for _ in range(0 if self.done else self.steps):
            next(self._steps)

    def step(self) -> bool:
        """One bounded piece of the work; True when it is done (then :attr:`result` holds the answer)."""
        if not self.done:
            self.steps += 1
            try:
                next(self._steps)
            except StopIteration as stop:
                self.done, self.result = True, stop.value
        return self.done

    def run(self) -> Any:
        """Every remaining step at once (construction, tests): the result."""
        while not self.step():
            pass
        return self.result
