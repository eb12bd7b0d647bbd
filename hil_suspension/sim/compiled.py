"""Nonlinear closed loops (semi-active clipping, force saturation) stepped by compiled code.

A built-in :class:`hil_suspension.ecu.laws.ControlLaw` is ``F = g_b zs' + g_w zu' + g_t (zu' - zr')``,
set to zero where semi-active and ``F (zs' - zu') > 0``, clipped at its ``f_max`` and then at the
actuator's range: a branch per step. The plant ``x_{k+1} = Phi x_k + Gamma_u u_k + Gamma_r w_k`` is
stepped in its real modal form ``x = T z`` (``T^-1 Phi T`` block-diagonal, 1x1 and 2x2 blocks,
so a step costs a few multiplications per state; where the eigenbasis is ill-conditioned the
batch steps the loop in Python instead). Per step, the Gram matrix of ``v_k = [z_k; u_k; w_k]`` is accumulated (every
output's sum of squares is ``c G c^T`` at the end; :data:`GRAM_STEPS` steps at a time, in the
same order of ``k``) and ``body_accel`` is filtered by the Wk sections exactly as
:func:`scipy.signal.sosfilt` does (transposed direct form II). One thread, no state history
beyond those few steps. Needs ``numba`` (the ``fast`` extra); :data:`AVAILABLE` says whether it is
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

#: scenarios stepped together: the innermost, vectorised loop, of this fixed length (the last tile is
#: padded); 32 stepped as fast as 64 or 128 on the 2-core host and wastes less on padding
TILE = 32

#: steps whose Gram terms are summed at once in registers (one load and store of each Gram entry
#: per block of steps instead of per step)
GRAM_STEPS = 8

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


def _njit(**options):
    """``numba.njit(cache=True, **options)``, or without the on-disk cache where numba finds no
    writable place for it (a read-only install and home, as inside ``hil vm``'s guest): compiled
    once per process then, instead of failing at import."""
    def decorate(fn):
        try:
            return numba.njit(cache=True, **options)(fn)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return numba.njit(cache=False, **options)(fn)
    return decorate


if AVAILABLE:
    @_njit(fastmath={"contract"}, boundscheck=False)
    def _kernel(Jd, Bu, Br, Fb, Fw, Dt, gains, semi, fmax, low, high, c0, sos, W,  # pragma: no cover - compiled
                tn, tc, tw, tq):
        """:data:`TILE` scenarios (the last axis of every array but ``sos`` and ``W``) stepped together.

        The sizes are the lengths of the tuples ``tn``, ``tc``, ``tw``, ``tq`` (states, corners,
        wheels, Wk sections), compile-time constants, so every loop over them unrolls and the
        innermost loop always runs over the scenarios, contiguous and of a fixed length: it
        vectorises. ``H`` holds ``v_k = [z_k; u_k; w_k]`` for :data:`GRAM_STEPS` steps; the Gram
        matrix is then accumulated from them in 2x2 blocks kept in registers, in the same order
        of ``k`` as one step at a time (same rounding), each entry loaded and stored once per
        block of steps."""
        n, nc, nw, nq, N = len(tn), len(tc), len(tw), len(tq), W.shape[1]
        m = n + nc + nw
        nb = (m + 1) // 2  # 2x2 blocks of the Gram matrix (an odd m padded by a zero row)
        H = np.zeros((GRAM_STEPS + 1, 2 * nb, TILE))
        G = np.zeros((nb * (nb + 1) // 2, 4, TILE))
        zi = np.zeros((nq, 2, TILE))
        wk = np.zeros(TILE)
        ok = True
        for k0 in range(0, N, GRAM_STEPS):
            steps = min(GRAM_STEPS, N - k0)
            for h in range(steps):
                k = k0 + h
                for s in range(TILE):  # the law's force per corner
                    for j in range(nw):
                        H[h, n + nc + j, s] = W[j, k]
                    for c in range(nc):
                        body = 0.0
                        wheel = 0.0
                        for i in range(n):
                            body += Fb[c, i, s] * H[h, i, s]
                            wheel += Fw[c, i, s] * H[h, i, s]
                        tdr = wheel  # the tyre deflection rate
                        for j in range(nw):
                            tdr += Dt[c, j, s] * H[h, n + nc + j, s]
                        f = gains[0, s] * body + gains[1, s] * wheel + gains[2, s] * tdr
                        off = semi[s] & (f * (body - wheel) > 0.0)
                        f = 0.0 if off else f
                        f = min(max(f, -fmax[s]), fmax[s])
                        H[h, n + c, s] = min(max(f, low[c, s]), high[c, s])
                for s in range(TILE):  # body_accel through the Wk sections (sosfilt, transposed DF II)
                    y = 0.0
                    for a in range(m):
                        y += c0[a, s] * H[h, a, s]
                    for q in range(nq):
                        out = sos[q, 0] * y + zi[q, 0, s]
                        zi[q, 0, s] = sos[q, 1] * y - sos[q, 4] * out + zi[q, 1, s]
                        zi[q, 1, s] = sos[q, 2] * y - sos[q, 5] * out
                        y = out
                    wk[s] += y * y
                for s in range(TILE):  # z_{k+1}, one 2x2 modal block at a time
                    for i in range(0, n, 2):
                        z0, z1 = H[h, i, s], H[h, i + 1, s]
                        acc0 = Jd[i, 0, s] * z0 + Jd[i, 1, s] * z1
                        acc1 = Jd[i + 1, 0, s] * z0 + Jd[i + 1, 1, s] * z1
                        for c in range(nc):
                            acc0 += Bu[i, c, s] * H[h, n + c, s]
                            acc1 += Bu[i + 1, c, s] * H[h, n + c, s]
                        for j in range(nw):
                            acc0 += Br[i, j, s] * H[h, n + nc + j, s]
                            acc1 += Br[i + 1, j, s] * H[h, n + nc + j, s]
                        H[h + 1, i, s] = acc0
                        H[h + 1, i + 1, s] = acc1
            if steps < GRAM_STEPS:  # the last, short block: its unused rows add exact zeros
                for i in range(n):
                    for s in range(TILE):
                        ok = ok and np.isfinite(H[steps, i, s])
                H[steps:GRAM_STEPS] = 0.0
            r = 0
            for A in range(0, 2 * nb, 2):
                for B in range(A, 2 * nb, 2):
                    for s in range(TILE):
                        g0, g1, g2, g3 = G[r, 0, s], G[r, 1, s], G[r, 2, s], G[r, 3, s]
                        for h in range(GRAM_STEPS):
                            a0, a1, b0, b1 = H[h, A, s], H[h, A + 1, s], H[h, B, s], H[h, B + 1, s]
                            g0 += a0 * b0
                            g1 += a0 * b1
                            g2 += a1 * b0
                            g3 += a1 * b1
                        G[r, 0, s], G[r, 1, s], G[r, 2, s], G[r, 3, s] = g0, g1, g2, g3
                    r += 1
            if steps == GRAM_STEPS:
                for i in range(n):  # z carried into the next block
                    for s in range(TILE):
                        H[0, i, s] = H[GRAM_STEPS, i, s]
        if N % GRAM_STEPS == 0:
            for i in range(n):
                for s in range(TILE):
                    ok = ok and np.isfinite(H[0, i, s])
        Gf = np.zeros((2 * nb, 2 * nb, TILE))
        r = 0
        for A in range(0, 2 * nb, 2):
            for B in range(A, 2 * nb, 2):
                for p in range(4):
                    a, b = A + p // 2, B + p % 2
                    for s in range(TILE):
                        Gf[a, b, s] = G[r, p, s]
                        Gf[b, a, s] = G[r, p, s]
                r += 1
        return Gf[:m, :m], wk, ok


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
    for t0 in range(0, len(idx), TILE):  # a tile's matrices, states and Gram sums stay in cache
        part = {key: val[t0:t0 + TILE] for key, val in stack.items()}
        args = [np.ascontiguousarray(np.moveaxis(np.array(val + val[-1:] * (TILE - len(val))), 0, -1))
                for val in part.values()]  # the last tile padded with copies of its last loop
        G, w2, ok = _kernel(*args, sos, Wc, (0,) * n2, (0,) * nc, (0,) * nw, (0,) * sos.shape[0])
        if not ok:
            raise UnstableError("a compiled loop's state became non-finite")
        for j, s in enumerate(idx[t0:t0 + TILE]):
            sums[s] = np.einsum("pa,ab,pb->p", Czs[t0 + j], G[:, :, j], Czs[t0 + j])
            wk[s] = w2[j]
    return sums, wk, [f is not None for f in forms]
