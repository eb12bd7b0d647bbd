"""Exact zero-order-hold discretisation.

For ``x' = A x + B u`` with ``u`` held constant over each step ``dt``::

    Phi   = e^{A dt}
    Gamma = int_0^dt e^{A s} ds B

both read off one matrix exponential of the block matrix ``[[A, B], [0, 0]] dt``
(Van Loan).  The road enters as its velocity over the step, ``(zr[k+1]-zr[k])/dt``,
so a piecewise-linear road profile between samples is reproduced exactly.
"""

from __future__ import annotations

import numpy as np


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(Phi, Gamma)`` of the exact ZOH discretisation of ``(A, B)`` at ``dt``."""
    from scipy.linalg import expm  # lazy: scipy.linalg is needed by a model, not by a node's --help

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]
