"""Compiled SQP for the force allocation (numba, ``cache=True``): the hand-written KKT / active-set step.

Problem (units scaled inside: force in uN, currents in A)::

    min (I - I_r)^T W (I - I_r)   s.t.   F_k(I) = I^T Q_k I = F_d,k  (k = 1..3),   lb <= I <= ub

Each iteration linearises the constraints (``J = 2 Q I``), takes the Lagrangian
Hessian ``2 W + 2 sum_k lambda_k Q_k`` (eigenvalues floored to stay positive
definite), and solves the bound-constrained equality QP by a small primal
active set on the KKT system; an l1 merit line search globalises it.
:func:`least_squares_force` is the best-effort fallback when ``F_d`` is out
of reach: bounded Levenberg-Marquardt on ``|F(I) - F_d|^2``.  :func:`allocate_multistart`
is the whole allocation (the starts, then the best effort) that
:class:`baselines.allocation.ForceAllocator` and the compiled controller both run.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from baselines.scaling import SOLVER_UNITS_PER_NEWTON
from eddy_gym.kernels.small_linalg import (
    cholesky_ok,
    dot,
    matmul,
    matmul_bt,
    matvec,
    quad_form,
    solve,
    sym_eigh,
    vecmat,
)

__all__ = [
    "force_quadratics",
    "sqp_solve",
    "least_squares_force",
    "forces_of",
    "force_jacobian",
    "project_to_force",
    "force_tolerance",
    "allocate_multistart",
]


@njit(cache=True)
def force_quadratics(a, scale):
    """Q (3, n, n), symmetric, with F_k = I^T Q_k I, from an actuation matrix a (8, n) and scale (N per T^2/m)."""
    n = a.shape[1]
    q = np.zeros((3, n, n))
    g = np.zeros((3, 3, n))  # full gradient per coil: g[i, k, c] = dB_i/dx_k
    for c in range(n):
        xx, xy, xz, yy, yz = a[3, c], a[4, c], a[5, c], a[6, c], a[7, c]
        g[0, 0, c], g[0, 1, c], g[0, 2, c] = xx, xy, xz
        g[1, 0, c], g[1, 1, c], g[1, 2, c] = xy, yy, yz
        g[2, 0, c], g[2, 1, c], g[2, 2, c] = xz, yz, -(xx + yy)
    for k in range(3):
        for c in range(n):
            for d in range(n):
                acc = 0.0
                for i in range(3):
                    acc += g[i, k, c] * a[i, d]
                q[k, c, d] += 0.5 * scale * acc
                q[k, d, c] += 0.5 * scale * acc
    return q


@njit(cache=True)
def forces_of(q, x):
    out = np.empty(3)
    for k in range(3):
        out[k] = quad_form(x, q[k])
    return out


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def force_jacobian(q, x):  # pragma: no cover - compiled
    """d F / d I at currents ``x``: row k is ``2 Q_k x`` (3, n).  Filled element by element: a row
    assignment would also compile numba's shape-error message."""
    n = x.shape[0]
    jac = np.empty((3, n))
    for k in range(3):
        row = matvec(q[k], x)
        for j in range(n):
            jac[k, j] = 2.0 * row[j]
    return jac


@njit(cache=True)
def _make_pd(h, jac, floor):
    """A positive definite Hessian with the same QP solution on {J d = -c}.

    Adding sigma J^T J changes the subproblem's objective by a constant on the
    linearised constraint set, so it keeps Newton's step (and superlinear
    convergence) whenever the reduced Hessian is positive definite; only if
    that fails are the eigenvalues floored.
    """
    jtj = matmul(jac.T, jac)
    base = max(np.trace(h), floor) / max(np.trace(jtj), 1e-300)
    for sigma in (0.0, 10.0 * base, 1000.0 * base):
        hs = h + sigma * jtj
        if cholesky_ok(hs, floor):  # smallest eigenvalue above the floor
            return hs
    vals, vecs = sym_eigh(h)
    for i in range(vals.shape[0]):
        if vals[i] < floor:
            vals[i] = floor
    return matmul_bt(vecs * vals, vecs)


@njit(cache=True)
def _qp_step(h, g, jac, c, lo, hi):
    """min 1/2 d^T h d + g^T d  s.t.  jac d = -c, lo <= d <= hi: primal active set on the KKT system."""
    n = g.shape[0]
    m = jac.shape[0]
    state = np.zeros(n, dtype=np.int64)  # 0 free, -1 at lo, +1 at hi
    d = np.zeros(n)
    lam = np.zeros(m)
    for _ in range(2 * n + 4):
        free = np.nonzero(state == 0)[0]
        nf = free.shape[0]
        dfix = np.zeros(n)
        for j in range(n):
            if state[j] == -1:
                dfix[j] = lo[j]
            elif state[j] == 1:
                dfix[j] = hi[j]
        kkt = np.zeros((nf + m, nf + m))
        rhs = np.zeros(nf + m)
        hd = matvec(h, dfix)
        jd = matvec(jac, dfix)
        for a in range(nf):
            for b in range(nf):
                kkt[a, b] = h[free[a], free[b]]
            rhs[a] = -g[free[a]] - hd[free[a]]
            for k in range(m):
                kkt[a, nf + k] = jac[k, free[a]]
                kkt[nf + k, a] = jac[k, free[a]]
        for k in range(m):
            kkt[nf + k, nf + k] = -1e-10  # keeps the system solvable when fewer than m free variables
            rhs[nf + k] = -c[k] - jd[k]
        sol = solve(kkt, rhs)
        d = dfix.copy()
        for a in range(nf):
            d[free[a]] = sol[a]
        for k in range(m):
            lam[k] = sol[nf + k]
        # primal feasibility: fix the worst violated free variable
        worst, which, side = 1e-12, -1, 0
        for a in range(nf):
            j = free[a]
            if d[j] < lo[j] and lo[j] - d[j] > worst:
                worst, which, side = lo[j] - d[j], j, -1
            elif d[j] > hi[j] and d[j] - hi[j] > worst:
                worst, which, side = d[j] - hi[j], j, 1
        if which >= 0:
            state[which] = side
            continue
        # dual feasibility: release the bound whose multiplier has the wrong sign
        r = matvec(h, d) + g + vecmat(lam, jac)
        worst, which = 1e-12, -1
        for j in range(n):
            if state[j] == -1 and r[j] < -worst:
                worst, which = -r[j], j
            elif state[j] == 1 and r[j] > worst:
                worst, which = r[j], j
        if which >= 0:
            state[which] = 0
            continue
        break
    for j in range(n):
        d[j] = min(max(d[j], lo[j]), hi[j])
    return d, lam


STALL_STEP_A = 1e-6
"""An SQP step shorter than this (A) while the force is missed counts toward a stall."""
STALL_ITERATIONS = 3
"""Consecutive such steps that end a start as failed (:func:`sqp_solve`'s ``stall``).  Measured on
889 infeasible requests: 87% of the failed starts stop moving for good within 1-20 of the 40
iterations; the answers of feasible requests do not change (docs/benchmarks.md)."""


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def sqp_solve(q, fd, w, iref, lb, ub, x0, max_iter, tol, stall):
    """SQP from x0; returns (currents, converged, iterations, |F - F_d| in q's force units).

    ``stall`` > 0 ends the start as failed after that many consecutive steps shorter than
    :data:`STALL_STEP_A` with the force missed (0: run all ``max_iter`` iterations)."""
    n = x0.shape[0]
    x = np.empty(n)
    for j in range(n):
        x[j] = min(max(x0[j], lb[j]), ub[j])
    lam = np.zeros(3)
    rho = 1.0
    it = 0
    still = 0
    for it in range(1, max_iter + 1):
        f = forces_of(q, x)
        c = f - fd
        jac = force_jacobian(q, x)
        if np.sum(jac * jac) == 0.0:  # at I = 0 the force has no linearisation: a failed start, not NaN
            return x, False, it, math.sqrt(dot(c, c))
        h = 2.0 * w
        for k in range(3):
            h = h + 2.0 * lam[k] * q[k]
        h = _make_pd(h, jac, 1e-3 * np.trace(w) / n)
        g = 2.0 * matvec(w, x - iref)
        d, lam_new = _qp_step(h, g, jac, c, lb - x, ub - x)
        rho = max(rho, 1.5 * np.max(np.abs(lam_new)) + 1e-3)
        diff = x - iref
        merit0 = quad_form(diff, w) + rho * np.sum(np.abs(c))
        deriv = dot(g, d) - rho * np.sum(np.abs(c))
        step = 1.0
        for _ in range(30):
            xn = x + step * d
            cn = forces_of(q, xn) - fd
            dn = xn - iref
            merit = quad_form(dn, w) + rho * np.sum(np.abs(cn))
            if merit <= merit0 + 1e-4 * step * min(deriv, 0.0):
                break
            step *= 0.5
        x = x + step * d
        for j in range(n):
            x[j] = min(max(x[j], lb[j]), ub[j])
        lam = lam_new
        res = np.sqrt(np.sum((forces_of(q, x) - fd) ** 2))
        moved = step * math.sqrt(dot(d, d))
        if res <= tol and moved <= 1e-4:  # 0.1 mA: the next Newton step would be ~1e-8 A
            return x, True, it, res
        # a stall: the force is missed and the iterate has stopped moving (a stationary point of the
        # merit function, the usual end of an infeasible request): the remaining iterations would
        # leave it where it is
        still = still + 1 if (res > tol and moved <= STALL_STEP_A) else 0
        if stall > 0 and still >= stall:
            return x, False, it, res
    res = np.sqrt(np.sum((forces_of(q, x) - fd) ** 2))
    return x, res <= tol, it, res


@njit(cache=True)
def least_squares_force(q, fd, lb, ub, x0, max_iter):
    """Best effort: bounded Levenberg-Marquardt on |F(I) - F_d|^2 from x0; returns (currents, residual)."""
    n = x0.shape[0]
    x = np.empty(n)
    for j in range(n):
        x[j] = min(max(x0[j], lb[j]), ub[j])
    c = forces_of(q, x) - fd
    cost = dot(c, c)
    mu = 1e-3
    for _ in range(max_iter):
        jac = force_jacobian(q, x)
        jtj = matmul(jac.T, jac)
        scale = np.trace(jtj) / n + 1e-30
        accepted = False
        for _ in range(12):
            d = solve(jtj + mu * scale * np.eye(n), -vecmat(c, jac))
            xn = np.empty(n)
            for j in range(n):
                xn[j] = min(max(x[j] + d[j], lb[j]), ub[j])
            cn = forces_of(q, xn) - fd
            if dot(cn, cn) < cost:
                x, c, cost = xn, cn, dot(cn, cn)
                mu = max(mu / 3.0, 1e-9)
                accepted = True
                break
            mu *= 4.0
        if not accepted or cost == 0.0:
            break
    return x, math.sqrt(cost)


@njit(cache=True)
def project_to_force(q, x, fd, lb, ub, iterations):
    """``x`` moved onto ``F(x) = fd`` by minimum-norm (slightly damped) Gauss-Newton steps, coils at
    a bound held there.

    For currents rounded from an optimiser's answer: the result is a function of ``x`` alone
    (fixed-order arithmetic), with the force exact to rounding.  Returns the new currents.
    """
    n = x.shape[0]
    y = x.copy()
    for _ in range(iterations):
        r = fd - forces_of(q, y)
        jac = force_jacobian(q, y)
        for j in range(n):
            if y[j] <= lb[j] or y[j] >= ub[j]:
                for k in range(3):
                    jac[k, j] = 0.0
        jjt = matmul_bt(jac, jac)
        ridge = 1e-12 * (jjt[0, 0] + jjt[1, 1] + jjt[2, 2]) + 1e-300  # rank-deficient with 2 free coils
        for k in range(3):
            jjt[k, k] += ridge
        step = vecmat(solve(jjt, r), jac)
        for j in range(n):
            y[j] = min(max(y[j] + step[j], lb[j]), ub[j])
    return y


@njit(cache=True)
def force_tolerance(fd):
    """The force residual that counts as reached for a request ``fd`` (3,) in uN: 1e-9 N or 1e-6 of |fd|."""
    return max(1e-9 * SOLVER_UNITS_PER_NEWTON, 1e-6 * math.sqrt(fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2]))


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def allocate_multistart(q, fd, w, iref, lb, ub, warm, has_warm, fallback, max_iter, stall):
    """The force allocation: SQP from each start until one reaches ``fd``, else the best effort.

    Starts: the warm start ``warm`` (A; only if ``has_warm``), the reference ``iref`` (A; unless
    zero), then the seeded ``fallback`` starts (S, n) (A) while no start has reached the force.  If
    none converges, bounded least squares on the force from the warm start (continuity), or, where
    that start is zero currents (no linearisation of the quadratic force) or missing, from the best
    restart.  Never NaN: a non-finite best effort gives zero currents.

    :param q: force quadratics (3, n, n) (uN/A^2); :param fd: requested force (3,) (uN)
    :param w: weight W (n, n); :param lb, ub: current bounds (n,) (A)
    :param max_iter: SQP iterations per start
    :param stall: a start that stalls this many iterations ends early (:func:`sqp_solve`; 0: never)
    :return: (currents (n,) (A), converged, SQP iterations over all starts, |F - F_d| (uN))
    """
    n = iref.shape[0]
    tol = force_tolerance(fd)
    nonzero = False
    for j in range(n):
        if iref[j] != 0.0:
            nonzero = True
    n_starts = (1 if has_warm else 0) + (1 if nonzero else 0)
    best_res = np.inf
    have_best = False
    best_x = np.zeros(n)
    iterations = 0
    for k in range(n_starts + fallback.shape[0]):
        if k >= n_starts and have_best and best_res <= tol:
            break
        if k == 0 and has_warm:
            x0 = warm.copy()
        elif k < n_starts:
            x0 = iref.copy()
        else:
            x0 = fallback[k - n_starts].copy()
        x, ok, it, res = sqp_solve(q, fd, w, iref, lb, ub, x0, max_iter, tol, stall)
        iterations += it
        if ok:
            return x, True, iterations, res
        if res < best_res:
            best_res, have_best, best_x = res, True, x  # each solve returns a new array
    if has_warm and np.any(warm != 0.0):
        start = warm.copy()
    elif not has_warm and nonzero:
        start = iref.copy()  # the first start when there is no warm one
    elif have_best:
        start = best_x
    else:
        start = np.zeros(n)
    x, res = least_squares_force(q, fd, lb, ub, start, 60)
    for j in range(n):
        if not math.isfinite(x[j]):
            return np.zeros(n), False, iterations, math.sqrt(fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2])
    return x, res <= tol, iterations, res
