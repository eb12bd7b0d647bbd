"""Nonlinear closed loops (semi-active clipping, force saturation) stepped by compiled code.

A built-in :class:`hil_suspension.ecu.laws.ControlLaw` is ``F = g_b zs' + g_w zu' + g_t (zu' - zr')``,
set to zero where semi-active and ``F (zs' - zu') > 0``, clipped at its ``f_max`` and then at the
actuator's range: a branch per step. The plant ``x_{k+1} = Phi x_k + Gamma_u u_k + Gamma_r w_k`` is
stepped in its real modal form ``x = T z`` (``T^-1 Phi T`` block-diagonal, 1x1 and 2x2 blocks,
so a step costs a few multiplications per state; a dense ``Phi`` where the eigenbasis is
ill-conditioned). Per step, the Gram matrix of ``v_k = [z_k; u_k; w_k]`` is accumulated (every
output's sum of squares is ``c G c^T`` at the end) and ``body_accel`` is filtered by the Wk
sections exactly as :func:`scipy.signal.sosfilt` does (transposed direct form II). One thread,
no state history. Needs ``numba`` (the ``fast`` extra); :data:`AVAILABLE` says whether it is
installed, and :func:`why_not` why a loop cannot be compiled.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from hil_suspension.ecu.laws import ControlLaw
from hil_suspension.plant.weighting import wk_sos

from hil_suspension.sim.offline import ClosedLoop, UnstableError, feature_matrices

try:
    import numba
except ImportError:  # the ``fast`` extra is not installed: the batch steps these loops in Python
    numba = None

#: True when numba is installed
AVAILABLE = numba is not None

#: scenarios stepped together (the innermost, vectorised loop)
TILE = 64

#: largest condition number of the real modal basis used; above it the dense Phi is stepped
CONDITION_LIMIT = 1e8


def why_not(loop: ClosedLoop) -> str | None:
    """Why ``loop`` cannot be stepped by :func:`sums_of_squares` (one phrase), or ``None``."""
    if not AVAILABLE:
        return "numba is not installed (pip install '.[fast]')"
    law = loop.law
    if not isinstance(law, ControlLaw) or type(law).__call__ is not ControlLaw.__call__:
        return f"law {law!r} is not a built-in gain law"
    return None


def real_modal(Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(T, J)`` with ``Phi = T J T^-1``, ``J`` real and made of 2x2 diagonal blocks on the state
    pairs ``(0, 1), (2, 3), ...`` (``[[a, b], [-b, a]]`` for a mode ``a + ib``, complex pairs first,
    then the real modes two by two); ``None`` when the eigenbasis is ill-conditioned
    (:data:`CONDITION_LIMIT`) or the modes do not pair up."""
    n = Phi.shape[0]
    lam, V = np.linalg.eig(Phi)
    T, J = np.zeros((n, n)), np.zeros((n, n))
    i, used = 0, np.zeros(n, dtype=bool)
    for q in np.argsort(-np.abs(lam.imag), kind="stable"):
        if used[q]:
            continue
        used[q] = True
        lq = lam[q]
        if abs(lq.imag) <= 1e-12 * max(abs(lq), 1.0):
            T[:, i], J[i, i] = V[:, q].real, lq.real
            i += 1
            continue
        if i % 2:
            return None
        partner = int(np.argmin(np.where(used, np.inf, np.abs(lam - np.conj(lq)))))
        used[partner] = True
        v, lp = (V[:, q], lq) if lq.imag > 0 else (V[:, partner], np.conj(lq))
        T[:, i], T[:, i + 1] = v.real, v.imag
        J[i:i + 2, i:i + 2] = [[lp.real, lp.imag], [-lp.imag, lp.real]]
        i += 2
    if i != n:
        return None
    d = np.linalg.norm(T, axis=0)
    T /= d  # unit columns: T diag(1/d), so J becomes diag(d) J diag(1/d)
    if np.linalg.cond(T) > CONDITION_LIMIT:
        return None
    return T, J * d[:, None] / d[None, :]


if AVAILABLE:
    @numba.njit(cache=True, fastmath={"contract"})
    def _kernel(Jd, Bu, Br, Fb, Fw, Dt, gains, semi, fmax, low, high, c0, sos, W):  # pragma: no cover - compiled
        """All scenarios (last axis) stepped together, so the innermost loops vectorise."""
        n, nc, S = Bu.shape
        nw, N = W.shape
        m = n + nc + nw
        v = np.zeros((m, S))
        zn = np.zeros((n, S))
        G = np.zeros((m, m, S))
        zi = np.zeros((sos.shape[0], 2, S))
        wk = np.zeros(S)
        body = np.zeros(S)
        wheel = np.zeros(S)
        y = np.zeros(S)
        for k in range(N):
            for j in range(nw):
                wj = W[j, k]
                for s in range(S):
                    v[n + nc + j, s] = wj
            for c in range(nc):
                body[:] = 0.0
                wheel[:] = 0.0
                for i in range(n):
                    for s in range(S):
                        body[s] += Fb[c, i, s] * v[i, s]
                        wheel[s] += Fw[c, i, s] * v[i, s]
                for s in range(S):
                    tdr = wheel[s]
                    for j in range(nw):
                        tdr += Dt[c, j, s] * v[n + nc + j, s]
                    f = gains[0, s] * body[s] + gains[1, s] * wheel[s] + gains[2, s] * tdr
                    if semi[s] and f * (body[s] - wheel[s]) > 0.0:
                        f = 0.0
                    f = min(max(f, -fmax[s]), fmax[s])
                    v[n + c, s] = min(max(f, low[c, s]), high[c, s])
            for a in range(m):
                for b in range(a, m):
                    for s in range(S):
                        G[a, b, s] += v[a, s] * v[b, s]
            y[:] = 0.0
            for a in range(m):
                for s in range(S):
                    y[s] += c0[a, s] * v[a, s]
            for q in range(sos.shape[0]):  # sosfilt: transposed direct form II per section
                b0, b1, b2, a1, a2 = sos[q, 0], sos[q, 1], sos[q, 2], sos[q, 4], sos[q, 5]
                for s in range(S):
                    out = b0 * y[s] + zi[q, 0, s]
                    zi[q, 0, s] = b1 * y[s] - a1 * out + zi[q, 1, s]
                    zi[q, 1, s] = b2 * y[s] - a2 * out
                    y[s] = out
            for s in range(S):
                wk[s] += y[s] * y[s]
            for i in range(n):
                p = i - i % 2
                for s in range(S):
                    acc = Jd[i, 0, s] * v[p, s] + Jd[i, 1, s] * v[p + 1, s]
                    for c in range(nc):
                        acc += Bu[i, c, s] * v[n + c, s]
                    for j in range(nw):
                        acc += Br[i, j, s] * v[n + nc + j, s]
                    zn[i, s] = acc
            for i in range(n):
                for s in range(S):
                    v[i, s] = zn[i, s]
        for a in range(m):
            for b in range(a):
                for s in range(S):
                    G[a, b, s] = G[b, a, s]
        return G, wk, np.isfinite(v[:n]).all()


def sums_of_squares(loops: Sequence[ClosedLoop], W: np.ndarray,
                    rows: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, list[bool]]:
    """Per loop, ``sum_k y_k^2`` of its output rows (``rows[s]`` over ``[x; u; w]``, row 0
    ``body_accel``) and the sum of squares of the Wk-weighted row 0, all ``loops`` (same states,
    corners and ``dt``; each :func:`why_not` ``None``) stepped together on road velocities ``W``
    (``(n_w, N)``). Returns ``(sums (S, p), wk (S,), compiled)``: ``compiled[s]`` False (and NaN)
    where the modal basis is ill-conditioned. Raises :class:`UnstableError` if a state becomes
    non-finite."""
    S, p = len(loops), rows[0].shape[0] if rows else 0
    sums, wk = np.full((S, p), np.nan), np.full(S, np.nan)
    forms = [real_modal(lp.Phi) for lp in loops]
    idx = [s for s, f in enumerate(forms) if f is not None]
    if not idx:
        return sums, wk, [False] * S
    first = loops[idx[0]]
    n, nc, nw = first.plant.n_states, first.vehicle.n_corners, W.shape[0]
    n2 = n + n % 2  # a spare state pads an odd count to whole pairs
    stack = {key: [] for key in ("Jd", "Bu", "Br", "Fb", "Fw", "Dt", "gains", "semi", "fmax", "low", "high", "c0")}
    Czs = []
    for s in idx:
        loop, (T, J) = loops[s], forms[s]
        law, plant = loop.law, loop.plant
        Ti = np.linalg.inv(T)
        pad = np.zeros((n2, n2))
        pad[:n, :n] = J
        stack["Jd"].append(np.array([pad[i, i - i % 2:i - i % 2 + 2] for i in range(n2)]))
        stack["Bu"].append(np.vstack([Ti @ loop.Gamma_u, np.zeros((n2 - n, nc))]))
        stack["Br"].append(np.vstack([Ti @ loop.Gamma_r, np.zeros((n2 - n, nw))]))
        Cb, Cw, Dt = feature_matrices(plant)
        stack["Fb"].append(np.hstack([Cb @ T, np.zeros((nc, n2 - n))]))
        stack["Fw"].append(np.hstack([Cw @ T, np.zeros((nc, n2 - n))]))
        stack["Dt"].append(Dt)
        stack["gains"].append(np.array(law.gains(), dtype=float))
        stack["semi"].append(bool(law.semi_active))
        stack["fmax"].append(np.inf if law.f_max is None else float(law.f_max))
        rng = plant.actuator.range()
        bounds = np.broadcast_to(np.array(rng if rng is not None else [(-np.inf, np.inf)], dtype=float), (nc, 2))
        stack["low"].append(bounds[:, 0])
        stack["high"].append(bounds[:, 1])
        Cz = np.hstack([rows[s][:, :n] @ T, np.zeros((p, n2 - n)), rows[s][:, n:]])  # C x = (C T) z
        Czs.append(Cz)
        stack["c0"].append(Cz[0])
    sos, Wc = wk_sos(1.0 / first.dt), np.ascontiguousarray(W)
    for t0 in range(0, len(idx), TILE):  # a tile's matrices, states and Gram sums stay in L1
        args = [np.ascontiguousarray(np.moveaxis(np.array(val[t0:t0 + TILE]), 0, -1)) for val in stack.values()]
        G, w2, ok = _kernel(*args, sos, Wc)
        if not ok:
            raise UnstableError("a compiled loop's state became non-finite")
        for j, s in enumerate(idx[t0:t0 + TILE]):
            sums[s] = np.einsum("pa,ab,pb->p", Czs[t0 + j], G[:, :, j], Czs[t0 + j])
            wk[s] = w2[j]
    return sums, wk, [f is not None for f in forms]
