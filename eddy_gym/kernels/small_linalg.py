"""Small dense linear algebra with a fixed order of operations (numba, ``cache=True``).

The per-step kernels (the plant, the EKFs, the SQP allocation and its fallback) work on
matrices of a few rows: 3 x 3 innovations, 6 x 6 or 7 x 7 covariances, 5 x 5 Hessians and
KKT systems of at most 8 x 8.  numba compiles ``@`` and ``np.linalg`` into calls to BLAS and
LAPACK, whose kernels (and so the last bits of their sums) change with the library, the CPU
kernel it picks and its thread count.  A closed-loop trial amplifies one such bit into a
different trial.  Every routine here sums in index order, so its result depends only on its
inputs and on IEEE arithmetic, and at these sizes a plain loop is also faster than a BLAS call.

``tests/test_small_linalg.py`` checks each routine against numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "dot",
    "matvec",
    "vecmat",
    "matmul",
    "matmul_bt",
    "sandwich",
    "quad_form",
    "solve",
    "inv",
    "cholesky_ok",
    "cholesky_into",
    "sym_eigh",
    "JACOBI_SWEEPS",
]

JACOBI_SWEEPS = 60
"""Most sweeps of the cyclic Jacobi eigensolver (it converges quadratically: 5 x 5 needs ~6)."""


@njit(cache=True)
def dot(x, y):  # pragma: no cover - compiled
    """``x @ y`` for vectors, summed in index order."""
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * y[i]
    return acc


@njit(cache=True)
def matvec(a, x):  # pragma: no cover - compiled
    """``a @ x`` for a matrix (m, n) and a vector (n,)."""
    m, n = a.shape
    out = np.empty(m)
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += a[i, j] * x[j]
        out[i] = acc
    return out


@njit(cache=True)
def vecmat(x, a):  # pragma: no cover - compiled
    """``x @ a`` for a vector (m,) and a matrix (m, n): :func:`matvec` of ``a.T``, the same sums."""
    return matvec(a.T, x)


@njit(cache=True)
def matmul(a, b):  # pragma: no cover - compiled
    """``a @ b`` for matrices (m, k) and (k, n)."""
    m, k = a.shape
    n = b.shape[1]
    out = np.empty((m, n))
    for i in range(m):
        for j in range(n):
            acc = 0.0
            for r in range(k):
                acc += a[i, r] * b[r, j]
            out[i, j] = acc
    return out


@njit(cache=True)
def matmul_bt(a, b):  # pragma: no cover - compiled
    """``a @ b.T`` for matrices (m, k) and (n, k)."""
    return matmul(a, b.T)


@njit(cache=True)
def sandwich(a, p):  # pragma: no cover - compiled
    """``a @ p @ a.T`` for a (m, n) and p (n, n), as ``(a @ p) @ a.T``."""
    return matmul_bt(matmul(a, p), a)


@njit(cache=True)
def quad_form(x, a):  # pragma: no cover - compiled
    """``x @ a @ x``, as ``x @ (a @ x)``."""
    return dot(x, matvec(a, x))


@njit(cache=True)
def solve(a, b):  # pragma: no cover - compiled
    """``x`` with ``a @ x = b`` for a square a (n, n) and b (n,): Gaussian elimination with
    partial pivoting (the first row of largest magnitude wins a tie).

    :raises ZeroDivisionError: a exactly singular (a zero pivot)
    """
    n = a.shape[0]
    m = a.copy()
    x = b.copy()
    for col in range(n):
        piv, big = col, abs(m[col, col])
        for r in range(col + 1, n):
            v = abs(m[r, col])
            if v > big:
                piv, big = r, v
        if big == 0.0:
            raise ZeroDivisionError("solve: singular matrix")
        if piv != col:
            for c in range(n):
                m[col, c], m[piv, c] = m[piv, c], m[col, c]
            x[col], x[piv] = x[piv], x[col]
        d = m[col, col]
        for r in range(col + 1, n):
            f = m[r, col] / d
            if f != 0.0:
                for c in range(col, n):
                    m[r, c] -= f * m[col, c]
                x[r] -= f * x[col]
    for r in range(n - 1, -1, -1):
        acc = x[r]
        for c in range(r + 1, n):
            acc -= m[r, c] * x[c]
        x[r] = acc / m[r, r]
    return x


@njit(cache=True)
def inv(a):  # pragma: no cover - compiled
    """``a``'s inverse (n, n), column by column through :func:`solve`."""
    n = a.shape[0]
    out = np.empty((n, n))
    e = np.zeros(n)
    for j in range(n):
        e[:] = 0.0
        e[j] = 1.0
        col = solve(a, e)
        for i in range(n):
            out[i, j] = col[i]
    return out


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def cholesky_into(a, shift, floor, low):  # pragma: no cover - compiled
    """Factor the symmetric ``a - shift * I`` as ``low low^T`` into the lower triangle of ``low``
    (n, n; zeros above it); False, stopping, at the first pivot not above ``floor * a[i, i]``
    (``floor`` 0: not above zero), where it is not positive definite to that tolerance."""
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j] - (shift if i == j else 0.0)
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            if i == j:
                if not acc > (floor * a[i, i] if floor != 0.0 else 0.0):
                    return False
                low[i, i] = math.sqrt(acc)
            else:
                low[i, j] = acc / low[j, j]
    return True


@njit(cache=True)
def cholesky_ok(a, shift):  # pragma: no cover - compiled
    """Whether the symmetric ``a - shift * I`` is positive definite (its Cholesky factorisation
    succeeds): the smallest eigenvalue of ``a`` exceeds ``shift``, up to rounding."""
    n = a.shape[0]
    return cholesky_into(a, shift, 0.0, np.zeros((n, n)))


@njit(cache=True)
def sym_eigh(a):  # pragma: no cover - compiled
    """Eigenvalues (ascending) and eigenvectors (columns) of the symmetric ``a`` (n, n), by
    cyclic Jacobi rotations (only ``a``'s lower triangle is read)."""
    n = a.shape[0]
    m = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            m[i, j] = a[i, j] if i >= j else a[j, i]
    v = np.eye(n)
    for _ in range(JACOBI_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = m[p, q]
                if abs(apq) <= 1e-20 * (abs(m[p, p]) + abs(m[q, q])) or apq == 0.0:
                    continue  # below rounding of the diagonal: no rotation
                rotated = True
                theta = (m[q, q] - m[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # columns p, q
                    mkp, mkq = m[k, p], m[k, q]
                    m[k, p] = c * mkp - s * mkq
                    m[k, q] = s * mkp + c * mkq
                for k in range(n):  # rows p, q
                    mpk, mqk = m[p, k], m[q, k]
                    m[p, k] = c * mpk - s * mqk
                    m[q, k] = s * mpk + c * mqk
                m[p, q] = 0.0
                m[q, p] = 0.0
                for k in range(n):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p] = c * vkp - s * vkq
                    v[k, q] = s * vkp + c * vkq
        if not rotated:
            break
    vals = np.empty(n)
    for i in range(n):
        vals[i] = m[i, i]
    # a stable insertion sort (NaN last), the order of np.argsort(kind="mergesort"): n is small,
    # and numpy's merge sort is a second of compiling on a first run
    order = np.arange(n)
    for j in range(1, n):
        key = order[j]
        kv = vals[key]
        k = j - 1
        while k >= 0 and (vals[order[k]] > kv or (vals[order[k]] != vals[order[k]] and kv == kv)):
            order[k + 1] = order[k]
            k -= 1
        order[k + 1] = key
    out_vals = np.empty(n)
    out_vecs = np.empty((n, n))
    for j in range(n):
        out_vals[j] = vals[order[j]]
        for i in range(n):
            out_vecs[i, j] = v[i, order[j]]
    return out_vals, out_vecs
