"""Sums of squares of a linear loop's outputs in closed form, from the road's autocorrelation.

For a linear loop ``x_{k+1} = A x_k + B w_k``, ``y_k = C x_k + D w_k``, ``x_0 = 0`` on ``k < N``
(the ISO 2631-1 Wk filter of ``body_accel`` appended as extra states, so its output is one more
row), take ``w_k = 0`` outside the window. Then, exactly::

    sum_{k<N} y_k^2 = sum_{k>=0} y_k^2 - sum_{k>=N} y_k^2

The first sum depends on the road only through its autocorrelation ``R(m) = sum_n w_n w_{n+m}^T``
(one FFT per road, shared by every scenario on it); with the impulse response in modal
coordinates (``A = V diag(lam) V^-1``, ``alpha = c V``, ``beta = V^-1 B``) it is a closed form in
``Gamma_iq = 1 / (1 - lam_i lam_q)`` and the power sums ``Psi_q = sum_m lam_q^(m-1) R(m)``. The
second is the free response after the window: ``(alpha z)^T Gamma (alpha z)`` from the final
modal state ``z_N = sum_m lam^m beta w_{N-1-m}``. Both power sums are truncated where
``|lam|^m`` is below :data:`POWER_TOL` (exact to round-off), and are computed for all
scenarios' eigenvalues in one matrix product a block of lags.

The Wk block's eigenvalues are the same in every scenario (the filter does not depend on the
loop): its eigenvectors are built from the block-triangular structure so its power sums are
computed once. A loop whose eigenbasis is ill-conditioned (:data:`CONDITION_LIMIT`) is
reported back, not solved, so the caller can step it instead.
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft
from scipy.signal import tf2ss

from hil_suspension.plant.weighting import wk_sos

#: largest condition number of the (unit-column) eigenbasis solved in closed form; round-off grows
#: with it. The half car with its Wk states is near 5e6 and agrees with simulate() to about 1e-11.
CONDITION_LIMIT = 1e8

#: power sums stop where every |lam|^m is below this
POWER_TOL = 1e-14

#: lags per block of the power sums
BLOCK = 512


@functools.lru_cache(maxsize=4)
def wk_state_space(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Af, Bf, Cf, Df)`` of the digital Wk filter at ``1/dt`` (its sections cascaded), the
    same causal, zero-initial-state filter as :func:`scipy.signal.sosfilt` with
    :func:`hil_suspension.plant.weighting.wk_sos`."""
    sos = wk_sos(1.0 / dt)
    blocks = [tf2ss(row[:3], row[3:]) for row in sos]
    n = sum(b[0].shape[0] for b in blocks)
    A, B, C, D = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((1, n)), np.ones((1, 1))
    i = 0
    for a, b, c, d in blocks:
        # section input = previous output: u_i = C x + D u
        k = a.shape[0]
        A[i:i + k, :i] = b @ C[:, :i]
        A[i:i + k, i:i + k] = a
        B[i:i + k] = b @ D
        C = np.hstack([d @ C[:, :i], c, np.zeros((1, n - i - k))])
        D = d @ D
        i += k
    return A, B, C, D


def autocorrelation(W: np.ndarray, lags: int) -> np.ndarray:
    """``R[m, a, b] = sum_n W[a, n] W[b, n + m]`` for ``0 <= m <= lags`` (zero beyond the data), by
    FFT (long enough that no lag wraps; ``R_ba(m)`` read at the negative lag of ``R_ab``)."""
    nw, N = W.shape
    nfft = next_fast_len(N + lags + 1, real=True)
    F = rfft(W, nfft, axis=1)
    R = np.zeros((lags + 1, nw, nw))
    m = min(lags, N - 1) + 1
    for a in range(nw):
        for b in range(a, nw):
            r = irfft(np.conj(F[a]) * F[b], nfft)
            R[:m, a, b] = r[:m]
            if b != a:
                R[0, b, a] = r[0]
                R[1:m, b, a] = r[nfft - 1:nfft - m:-1]
    return R


def power_sums(lam: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``sum_m lam_j^m X[m]`` for every ``lam_j``, ``(len(lam), X.shape[1])`` complex, each
    ``lam_j`` summed over the lags it needs (:func:`lags_needed`; eigenvalues grouped by that
    number, within a factor of two)."""
    out = np.zeros((lam.size, X.shape[1]), dtype=complex)
    need = np.array([lags_needed(lam[j:j + 1], X.shape[0]) for j in range(lam.size)])
    group = np.ceil(np.log2(np.maximum(need, 1))).astype(int)
    for g in np.unique(group):
        idx = np.flatnonzero(group == g)
        out[idx] = _block_sums(lam[idx], X[:int(need[idx].max())])
    return out


def _block_sums(lam: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``sum_m lam_j^m X[m]`` over all rows of ``X``, in blocks of :data:`BLOCK` lags: one real
    matrix product for the real and imaginary parts of the in-block powers, shared by every block."""
    L, k = X.shape
    nq = -(-L // BLOCK)
    Xb = np.zeros((nq * BLOCK, k))
    Xb[:L] = X
    Xb = Xb.reshape(nq, BLOCK, k).transpose(1, 0, 2).reshape(BLOCK, nq * k)
    log_lam = np.log(lam.astype(complex))
    P = np.exp(log_lam[:, None] * np.arange(BLOCK))
    T = (np.vstack([P.real, P.imag]) @ Xb).reshape(2, lam.size, nq, k)
    Q = np.exp(log_lam[:, None] * (BLOCK * np.arange(nq)))[:, None, :]
    return (np.matmul(Q.real, T[0]) - np.matmul(Q.imag, T[1]))[:, 0] + 1j * (
        np.matmul(Q.real, T[1]) + np.matmul(Q.imag, T[0]))[:, 0]


def lags_needed(lam: np.ndarray, N: int) -> int:
    """Lags after which every ``|lam|^m`` is below :data:`POWER_TOL` (at most ``N``)."""
    r = float(np.max(np.abs(lam))) if lam.size else 0.0
    if r <= 0.0:
        return 1
    if r >= 1.0:
        return N
    return int(min(N, np.ceil(np.log(POWER_TOL) / np.log(r)) + 1))


def _kept(lam: np.ndarray) -> np.ndarray:
    """Index of one mode of each conjugate pair (and every real mode)."""
    return np.flatnonzero(lam.imag >= -1e-12 * np.maximum(np.abs(lam), 1.0))


def _expand(lam: np.ndarray, keep: np.ndarray, sums: np.ndarray) -> np.ndarray:
    """Power sums of every mode from those of the kept ones (conjugate for the partner)."""
    out = np.empty((lam.size,) + sums.shape[1:], dtype=complex)
    out[keep] = sums
    for q in np.setdiff1d(np.arange(lam.size), keep):
        j = int(np.argmin(np.abs(lam[keep] - np.conj(lam[q]))))
        out[q] = np.conj(sums[j])
    return out


def sums_of_squares(systems: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                    W: np.ndarray, dt: float) -> tuple[np.ndarray, list[bool]]:
    """``sum_{k<N} y_k^2`` of every output row and of the Wk-weighted row 0, per loop.

    ``systems`` are ``(A, B, C, D)`` of stable loops (``C`` is ``(p, n)``; row 0 is Wk-weighted)
    on the road velocities ``W`` (``(n_w, N)``). Returns ``(p + 1)`` sums per loop (the last is
    Wk's; NaN where not solved) and, per loop, whether it was solved (False: eigenbasis
    ill-conditioned, step it instead).
    """
    nw, N = W.shape
    Af, Bf, Cf, Df = wk_state_space(dt)
    lam_f, Vf = np.linalg.eig(Af)
    nf = Af.shape[0]
    parts = []  # (lam, V, beta, alpha, d, solved)
    for A, B, C, D in systems:
        n = A.shape[0]
        lam1, V1 = np.linalg.eig(A)
        # augmented [[A, 0], [Bf C0, Af]]: loop modes [v1; (lam - Af)^-1 Bf C0 v1], Wk modes [0; vf]
        G = Bf @ C[:1]
        V = np.zeros((n + nf, n + nf), dtype=complex)
        V[:n, :n] = V1
        try:
            V[n:, :n] = np.linalg.solve(lam1[:, None, None] * np.eye(nf) - Af, (G @ V1).T[:, :, None])[:, :, 0].T
        except np.linalg.LinAlgError:
            parts.append(None)
            continue
        V[n:, n:] = Vf
        V /= np.linalg.norm(V, axis=0)
        if np.linalg.cond(V) > CONDITION_LIMIT:
            parts.append(None)
            continue
        Ba = np.vstack([B, Bf @ D[:1]])
        Ca = np.vstack([np.hstack([C, np.zeros((C.shape[0], nf))]), np.hstack([Df @ C[:1], Cf])])
        Da = np.vstack([D, Df @ D[:1]])
        parts.append((np.concatenate([lam1, lam_f]), V, np.linalg.solve(V, Ba), Ca @ V, Da))
    out = np.full((len(systems), systems[0][2].shape[0] + 1 if systems else 0), np.nan)
    solved = [p is not None for p in parts]
    if not any(solved):
        return out, solved
    # one set of power sums for the shared Wk modes and every loop's own kept modes
    keep_f = _kept(lam_f)
    own = [(p[0][:-nf], _kept(p[0][:-nf])) for p in parts if p is not None]
    lam_all = np.concatenate([lam_f[keep_f]] + [l1[k] for l1, k in own])
    L = lags_needed(lam_all, N)
    R = autocorrelation(W, L)
    X = np.hstack([R[1:L + 1].reshape(L, nw * nw), W[:, ::-1][:, :L].T])
    sums = power_sums(lam_all, X)
    wk_sums = _expand(lam_f, keep_f, sums[:keep_f.size])
    at = keep_f.size
    R0 = R[0]
    j = 0
    for s, p in enumerate(parts):
        if p is None:
            continue
        lam, V, beta, alpha, d = p
        l1, k1 = own[j]
        j += 1
        mine = np.concatenate([_expand(l1, k1, sums[at:at + k1.size]), wk_sums])
        at += k1.size
        Psi = mine[:, :nw * nw].reshape(-1, nw, nw)
        z = np.einsum("qa,qa->q", beta, mine[:, nw * nw:])
        Gam = 1.0 / (1.0 - lam[:, None] * lam[None, :])
        B0 = beta @ R0 @ beta.T
        E = np.einsum("qa,qab,ib->qi", beta, Psi, beta)
        e = np.einsum("qa,qab->qb", beta, Psi)
        M0 = Gam * B0
        M1 = lam[:, None] * Gam * E
        az = alpha * z[None, :]
        total = (np.einsum("pa,ab,pb->p", d, R0, d) + np.einsum("pq,qi,pi->p", alpha, M0, alpha)
                 + 2.0 * (np.einsum("pq,qb,pb->p", alpha, e, d) + np.einsum("pq,qi,pi->p", alpha, M1, alpha))
                 - np.einsum("pq,qi,pi->p", az, Gam, az))
        out[s] = total.real
    return out, solved
