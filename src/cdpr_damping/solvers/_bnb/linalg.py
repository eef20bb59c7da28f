"""Small dense kernels of the ``bnb`` search, written as loops.

No BLAS/LAPACK call on the search path, so that a multi-threaded BLAS cannot oversubscribe
the (shared) CPU and spoil a deadline.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["chol_solve", "copy_to", "dot", "grad", "matvec", "objective_nb", "rmatvec"]

_FM = {"reassoc", "contract", "nsz", "arcp"}  # no 'nnan'/'ninf': infinities are used


@njit(cache=True)
def copy_to(dst, src):
    """``dst[:] = src`` for 1-D arrays of one length, as a loop: numba's slice assignment
    checks the shapes and compiles, for its error message, numba's whole string formatting
    (about 4 s of the first compilation)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True, fastmath=_FM)
def dot(a, b):
    """``a'b``."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True, fastmath=_FM)
def matvec(A, v, out):
    """out = A v (A row-major)."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * v[j]
        out[i] = acc


@njit(cache=True, fastmath=_FM)
def rmatvec(A, v, out):
    """out = A' v (A row-major), skipping zero entries of v; returns the nonzeros of v."""
    out[:] = 0.0
    m = 0
    for i in range(A.shape[0]):
        vi = v[i]
        if vi != 0.0:
            m += 1
            for j in range(A.shape[1]):
                out[j] += A[i, j] * vi
    return m


@njit(cache=True, fastmath=_FM)
def grad(H, f, x, g):
    """g = H x + f for a 0/1 vector x (H symmetric: rows are columns); returns ``sum x``."""
    copy_to(g, f)
    n = x.shape[0]
    m = 0
    for i in range(n):
        if x[i] != 0.0:
            m += 1
            for j in range(n):
                g[j] += H[i, j]
    return m


@njit(cache=True, fastmath=_FM)
def chol_solve(M, b):
    """Solve M y = b for SPD M (overwritten by its Cholesky factor); returns y."""
    m = M.shape[0]
    for j in range(m):
        acc = M[j, j]
        for q in range(j):
            acc -= M[j, q] * M[j, q]
        if acc <= 0.0:
            acc = 1e-300
        ljj = np.sqrt(acc)
        M[j, j] = ljj
        for i in range(j + 1, m):
            acc = M[i, j]
            for q in range(j):
                acc -= M[i, q] * M[j, q]
            M[i, j] = acc / ljj
    y = b.copy()
    for i in range(m):
        acc = y[i]
        for q in range(i):
            acc -= M[i, q] * y[q]
        y[i] = acc / M[i, i]
    for i in range(m - 1, -1, -1):
        acc = y[i]
        for q in range(i + 1, m):
            acc -= M[q, i] * y[q]
        y[i] = acc / M[i, i]
    return y


@njit(cache=True)
def objective_nb(H, f, x):
    """1/2 x'Hx + f'x for a 0/1 vector x."""
    g = np.empty(x.shape[0])
    grad(H, f, x, g)
    return 0.5 * (dot(x, g) + dot(x, f))
