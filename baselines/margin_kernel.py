"""Compiled search for open-loop stable islands (numba, ``cache=True``): an SQP of our own.

The problem, in the solver's units (currents in A, force in uN, stiffness in mN/m)::

    max t   s.t.   F_k(I) = I^T Q_k I = F_d,k  (k = 1..3),
                   -eig_j(K(I)) - t >= 0      (j = 1..3, K = sum_cd I_c I_d M_cd),
                   -I_max <= I_c <= I_max

over ``x = [I, t]``.  Each iteration solves the quadratic subproblem (the constraints linearised,
``d eig_j / dI_c = v_j^T (dK/dI_c) v_j``) with a dual active-set method (Goldfarb and Idnani's:
it needs no feasible start), keeps a damped BFGS approximation of the Lagrangian's Hessian
(Powell's damping keeps it positive definite, as in SLSQP) and globalises the step with an l1
merit line search.  :func:`island_candidates` runs it from every start of a multistart search
in one call.  At these sizes (6 variables and 16 constraints for five coils) everything is plain loops.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from baselines.sqp_kernel import force_jacobian, forces_of
from eddy_gym.kernels.small_linalg import cholesky_into, cholesky_ok, dot, inv, matvec, sym_eigh

__all__ = [
    "margin_sqp",
    "island_candidates",
    "stiffness_of",
    "MAX_ITERATIONS",
    "CONVERGED",
    "ITERATION_LIMIT",
    "SUBPROBLEM_FAILED",
]

MAX_ITERATIONS = 100
"""SQP iterations per start (a start that has not converged by then fails)."""
_FTOL = 1e-10
"""Convergence: the margin (mN/m) changed by less than this and the constraints hold to it."""
_XTOL = 1e-8
"""Convergence also needs the last step to have moved no current by more than this (A): the
margin is flat to second order at its maximum, so a margin converged to ``_FTOL`` leaves the
currents uncertain to about sqrt(_FTOL), the size of their rounding unit."""
_STATIONARY_VIOLATION = 1e-7
_STATIONARY_ITERATIONS = 3
"""A start also ends as converged after this many iterations in a row with the margin changed by
less than ``_FTOL`` and the constraints held to ``_STATIONARY_VIOLATION`` (uN, mN/m)."""
_QP_MAX_ITER = 60
"""Active-set changes per quadratic subproblem."""
QP_SOLVED, QP_DEPENDENT, QP_ITERATION_LIMIT, QP_INFEASIBLE = 0, 1, 2, 3
"""How a quadratic subproblem ended."""
_SKIP_TOLERANCE = 1e-6
"""A constraint the subproblem cannot add (its normal in the span of the active ones) is left out
if it is violated by at most this (relative to 1 + |its bound|), else the subproblem is infeasible."""
_PIVOT_FLOOR = 1e-12
"""Active normals count as dependent when a Cholesky pivot falls below this times its diagonal."""
CONVERGED, ITERATION_LIMIT, SUBPROBLEM_FAILED = 0, 1, 2
"""How :func:`margin_sqp` ended."""


@njit(cache=True)
def stiffness_of(m, i):  # pragma: no cover - compiled
    """K = sum_cd I_c I_d M_cd (3, 3) at currents ``i`` (A); m (n, n, 3, 3), symmetric in (c, d)."""
    n = i.shape[0]
    k = np.zeros((3, 3))
    for c in range(n):
        for d in range(n):
            w = i[c] * i[d]
            for a in range(3):
                for b in range(3):
                    k[a, b] += w * m[c, d, a, b]
    return k


@njit(cache=True)
def _constraints(q, m, fd, x):  # pragma: no cover - compiled
    """Values (6,) and Jacobians (6, n + 1) of the 3 force equalities and the 3 eigenvalue
    inequalities at ``x = [I, t]``."""
    n = x.shape[0] - 1
    i = x[:n]
    c = np.empty(6)
    jac = np.zeros((6, n + 1))
    f = forces_of(q, i)
    fj = force_jacobian(q, i)
    for k in range(3):
        c[k] = f[k] - fd[k]
        for a in range(n):
            jac[k, a] = fj[k, a]
    vals, vecs = sym_eigh(stiffness_of(m, i))
    for j in range(3):
        c[3 + j] = -vals[j] - x[n]
        for a in range(n):
            # v_j^T (dK/dI_a) v_j with dK/dI_a = 2 sum_d M_ad I_d
            acc = 0.0
            for d in range(n):
                vmv = 0.0
                for r in range(3):
                    for s in range(3):
                        vmv += vecs[r, j] * m[a, d, r, s] * vecs[s, j]
                acc += vmv * x[d]
            jac[3 + j, a] = -2.0 * acc
        jac[3 + j, n] = -1.0
    return c, jac


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _spd_solve(a, b):  # pragma: no cover - compiled
    """``x`` with ``a x = b`` for a symmetric positive definite ``a``, by Cholesky; (x, ok), ok False
    when ``a`` is not positive definite."""
    n = a.shape[0]
    low = np.zeros((n, n))
    if not cholesky_into(a, 0.0, _PIVOT_FLOOR, low):
        return np.zeros(n), False
    y = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= low[i, k] * y[k]
        y[i] = acc / low[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= low[k, i] * x[k]
        x[i] = acc / low[i, i]
    return x, True


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _times(u, v):  # pragma: no cover - compiled
    """``u * v`` elementwise, as a loop (an array expression compiles numba's broadcasting too)."""
    out = np.empty(u.shape[0])
    for k in range(u.shape[0]):
        out[k] = u[k] * v[k]
    return out


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _identity(n):  # pragma: no cover - compiled
    """The n x n identity."""
    out = np.zeros((n, n))
    for k in range(n):
        out[k, k] = 1.0
    return out


@njit(cache=True)
def _qp(b, g, a, rhs, meq):  # pragma: no cover - compiled
    """min 1/2 d^T b d + g^T d  s.t.  a[:meq] d = rhs[:meq],  a[meq:] d >= rhs[meq:].

    The dual active-set method of Goldfarb and Idnani, each step's directions solved afresh
    (the active set is at most the problem's dimension).  ``b`` must be positive definite.
    A constraint whose normal lies in the span of the active ones and that already holds to
    rounding (a degenerate linearisation) is left out.  Returns (d, multipliers (signed:
    ``b d + g = a^T u``), status): :data:`QP_SOLVED`, :data:`QP_DEPENDENT` (the active normals
    became numerically dependent), :data:`QP_ITERATION_LIMIT` or :data:`QP_INFEASIBLE`."""
    nv = g.shape[0]
    nc = a.shape[0]
    h = inv(b)
    hg = matvec(h, g)
    d = np.empty(nv)
    for k in range(nv):
        d[k] = -hg[k]
    u = np.zeros(nc)  # multipliers of the signed normals
    sign = np.ones(nc)  # an equality is entered as the inequality its violation points to
    normal = np.empty((nc, nv))  # the signed normals, sign[j] * a[j]
    for j in range(nc):
        for k in range(nv):
            normal[j, k] = a[j, k]
    active = np.zeros(nc, dtype=np.bool_)
    skipped = np.zeros(nc, dtype=np.bool_)
    order = np.empty(nc, dtype=np.int64)  # the active set, in the order entered
    q = 0
    for _ in range(_QP_MAX_ITER):
        # the constraint to enter: an equality not yet active, else the most violated inequality
        p = -1
        worst = 0.0
        for j in range(meq):
            if not active[j] and not skipped[j]:
                s = dot(a[j], d) - rhs[j]
                p = j
                sign[j] = -1.0 if s > 0.0 else 1.0
                for k in range(nv):
                    normal[j, k] = sign[j] * a[j, k]
                break
        if p < 0:
            for j in range(meq, nc):
                if not active[j] and not skipped[j]:
                    s = dot(a[j], d) - rhs[j]
                    if s < worst - 1e-12 * (1.0 + abs(rhs[j])):
                        worst, p = s, j
        if p < 0:
            return d, _times(u, sign), QP_SOLVED
        npv = normal[p]
        up = 0.0
        for _inner in range(_QP_MAX_ITER):
            hn = matvec(h, npv)
            r = np.zeros(q)
            z = np.empty(nv)
            for k in range(nv):
                z[k] = hn[k]
            if q > 0:
                sm = np.empty((q, q))
                nh = np.empty((q, nv))  # N^T h
                for i in range(q):
                    hi = matvec(h, normal[order[i]])
                    for k in range(nv):
                        nh[i, k] = hi[k]
                for i in range(q):
                    nj = normal[order[i]]
                    for k in range(q):
                        sm[k, i] = dot(nh[k], nj)
                rhs_r = np.empty(q)
                for i in range(q):
                    rhs_r[i] = dot(nh[i], npv)
                r, solved = _spd_solve(sm, rhs_r)
                if not solved:  # the active normals have become dependent
                    return d, _times(u, sign), QP_DEPENDENT
                for i in range(q):
                    for k in range(nv):
                        z[k] -= r[i] * nh[i, k]
            s_p = sign[p] * (dot(a[p], d) - rhs[p])
            zn = dot(z, npv)
            t2 = -s_p / zn if zn > 1e-14 * (1.0 + dot(npv, hn)) else math.inf
            t1 = math.inf
            drop = -1
            for i in range(q):
                j = order[i]
                if j >= meq and r[i] > 0.0:
                    ratio = max(u[j], 0.0) / r[i]  # max: a multiplier rounded to -1e-17 is zero
                    if ratio < t1:
                        t1, drop = ratio, i
            if t1 == math.inf and t2 == math.inf:
                if s_p < -_SKIP_TOLERANCE * (1.0 + abs(rhs[p])):
                    return d, _times(u, sign), QP_INFEASIBLE
                # p's normal lies in the span of the active ones and p holds to rounding: a
                # degenerate linearisation (at a symmetric island a force component's gradient
                # vanishes).  p leaves the subproblem, keeping the multiplier it has gathered
                # (stationarity holds with it); the SQP's merit and convergence test still see p.
                u[p] = up
                skipped[p] = True
                break
            step = min(t1, t2)
            if t2 < math.inf:
                for k in range(nv):
                    d[k] += step * z[k]
            for i in range(q):
                u[order[i]] -= step * r[i]
            up += step
            if step == t2:
                u[p] = up
                active[p] = True
                order[q] = p
                q += 1
                break
            # a partial step: the constraint whose multiplier reached zero leaves
            jd = order[drop]
            active[jd] = False
            u[jd] = 0.0
            for i in range(drop, q - 1):
                order[i] = order[i + 1]
            q -= 1
        else:
            return d, _times(u, sign), QP_ITERATION_LIMIT
    return d, _times(u, sign), QP_ITERATION_LIMIT


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _merit(x, c, rho, n):  # pragma: no cover - compiled
    """The l1 merit: -t plus each constraint's violation times its weight ``rho`` (6,); and the
    violation's unweighted sum."""
    merit = -x[n]
    v = 0.0
    for j in range(6):
        vj = abs(c[j]) if j < 3 else max(0.0, -c[j])
        merit += rho[j] * vj
        v += vj
    return merit, v


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _step_to(x, d, step, limit):  # pragma: no cover - compiled
    """``x + step d``, its currents kept within +-limit (the subproblem keeps them there up to
    rounding)."""
    n = x.shape[0] - 1
    out = np.empty(x.shape[0])
    for k in range(n + 1):
        out[k] = x[k] + step * d[k]
        if k < n:
            out[k] = min(max(out[k], -limit), limit)
    return out


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _finish(x, out, status, iterations):  # pragma: no cover - compiled
    """Copy the end point ``x`` into ``out``; (status, iterations)."""
    for k in range(x.shape[0]):
        out[k] = x[k]
    return status, iterations


@njit(cache=True)
def margin_sqp(q, m, fd, x0, limit, max_iter, out):  # pragma: no cover - compiled
    """The SQP from ``x0 = [I, t]`` (A, mN/m): writes its end point into ``out`` (n + 1,) and
    returns (status, iterations), status :data:`CONVERGED`, :data:`ITERATION_LIMIT` or
    :data:`SUBPROBLEM_FAILED`.  (No array is returned: boxing one runs Python code, where a
    pending Ctrl-C would surface inside numba's wrapper as a SystemError.)

    :param q: (3, n, n) force quadratics (uN per A^2); :param m: (n, n, 3, 3) stiffness
        quadratics (mN/m per A^2); :param fd: the force to hold (uN); :param limit: |I_c| (A)"""
    n = x0.shape[0] - 1
    nv = n + 1
    x = np.empty(nv)
    for k in range(nv):
        x[k] = min(max(x0[k], -limit), limit) if k < n else x0[k]
    b = _identity(nv)
    g = np.zeros(nv)
    g[n] = -1.0  # the objective -t
    nc = 6 + 2 * n
    a = np.zeros((nc, nv))
    rhs = np.empty(nc)
    for k in range(n):  # the bounds, as d_k >= -limit - x_k and -d_k >= x_k - limit
        a[6 + 2 * k, k] = 1.0
        a[7 + 2 * k, k] = -1.0
    c, jac = _constraints(q, m, fd, x)
    rho = np.zeros(6)
    still = 0
    for it in range(1, max_iter + 1):
        for i in range(6):
            for k in range(nv):
                a[i, k] = jac[i, k]
            rhs[i] = -c[i]
        for k in range(n):
            rhs[6 + 2 * k] = -limit - x[k]
            rhs[7 + 2 * k] = x[k] - limit
        d, lam, status = _qp(b, g, a, rhs, 3)
        if status != QP_SOLVED:
            return _finish(x, out, SUBPROBLEM_FAILED, it)
        wviol = 0.0
        for i in range(6):  # SLSQP's weights: at least |lambda|, and decaying toward it
            rho[i] = max(abs(lam[i]), 0.5 * (rho[i] + abs(lam[i])))
            wviol += rho[i] * (abs(c[i]) if i < 3 else max(0.0, -c[i]))
        merit0, _viol0 = _merit(x, c, rho, n)
        deriv = dot(g, d) - wviol
        step = 1.0
        xn = _step_to(x, d, step, limit)
        cn, jacn = _constraints(q, m, fd, xn)
        # as SLSQP: a safeguarded quadratic interpolation, at least a tenth of the last step, and
        # the step taken after ten tries (the eigenvalue constraints are not smooth where
        # eigenvalues coincide, and at the optimum they usually do)
        for _ in range(10):
            merit, _v = _merit(xn, cn, rho, n)
            if merit <= merit0 + 0.1 * step * min(deriv, 0.0):
                break
            curv = (merit - merit0 - deriv * step) / (step * step)
            trial = -deriv / (2.0 * curv) if curv > 0.0 else 0.5 * step
            step = max(min(trial, 0.5 * step), 0.1 * step)
            xn = _step_to(x, d, step, limit)
            cn, jacn = _constraints(q, m, fd, xn)
        # damped BFGS on the Lagrangian's gradient (the bounds are linear: no curvature)
        s = np.empty(nv)
        for k in range(nv):
            s[k] = xn[k] - x[k]
        y = np.zeros(nv)
        for i in range(6):
            for k in range(nv):
                y[k] -= lam[i] * (jacn[i, k] - jac[i, k])
        bs = matvec(b, s)
        sbs = dot(s, bs)
        sy = dot(s, y)
        if sbs > 1e-300:
            if sy < 0.2 * sbs:
                theta = 0.8 * sbs / (sbs - sy)
                for k in range(nv):
                    y[k] = theta * y[k] + (1.0 - theta) * bs[k]
                sy = dot(s, y)
            if sy > 1e-300:
                for i in range(nv):
                    for k in range(nv):
                        b[i, k] += y[i] * y[k] / sy - bs[i] * bs[k] / sbs
        trace = 0.0
        for k in range(nv):
            trace += b[k, k]
        if not cholesky_ok(b, 1e-10 * trace / nv):  # rounding has cost the update its definiteness
            b = _identity(nv)
        change = abs(xn[n] - x[n])
        moved = 0.0
        for k in range(n):
            moved = max(moved, abs(xn[k] - x[k]))
        x, c, jac = xn, cn, jacn
        _m, viol = _merit(x, c, rho, n)
        if change < _FTOL and viol < _FTOL and moved < _XTOL:
            return _finish(x, out, CONVERGED, it)
        # where a force component's gradient vanishes (an island on a symmetry plane of the
        # array) the subproblem cannot see it, and its violation only shrinks slowly: a margin
        # that has stopped changing with the force met to a small fraction of a uN also ends
        still = still + 1 if (change < _FTOL and viol < _STATIONARY_VIOLATION) else 0
        if still >= _STATIONARY_ITERATIONS:
            return _finish(x, out, CONVERGED, it)
    return _finish(x, out, ITERATION_LIMIT, max_iter)


def island_candidates(q, m, fd, starts, limit, max_iter):
    """:func:`margin_sqp` from each row of ``starts`` (k, n + 1): the end points (k, n + 1) and
    whether each converged (k,).  Each start's end point depends on that start alone.

    A Python loop over the compiled SQP: a compiled loop would save about 5 us a start (0.3 ms of a
    64-start search) and cost about 2 s more of a first run's compile."""
    starts = np.array(starts, dtype=float)  # a writable copy: a read-only one would compile another signature
    out = np.empty(starts.shape)
    ok = np.zeros(starts.shape[0], dtype=bool)
    for s in range(starts.shape[0]):
        status, _it = margin_sqp(q, m, fd, starts[s], float(limit), int(max_iter), out[s])
        ok[s] = status == CONVERGED
    return out, ok
