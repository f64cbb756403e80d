"""`ForceAllocator`: currents for a desired force, the paper's SQP force inversion
(its force-inversion problem: minimise the weighted change from a current reference subject to
the force and the current limits).

    min (I - I_r)^T W (I - I_r)   s.t.   F(I) = F_d,   |I_i| <= I_max

with ``F(I) = s alpha [B(I)]_f G(I)`` quadratic in I.  The actuation matrix is
computed once per solve (compiled), the constraint quadratics ``Q_k`` from it,
and the allocation runs in :func:`baselines.sqp_kernel.allocate_multistart`, the
kernel the compiled controller runs too.  Starts: ``initial`` (warm start), then
``reference``, then a fixed set of seeded starts; if none reaches the force, the best-effort least-squares force within the limits (from the
warm start, to stay continuous; from the best restart if the warm start is zero currents, where the
force has no linearisation) is returned with ``success=False``.  Never NaN.

``solver="qpsolvers:<name>"`` solves each SQP subproblem with a qpsolvers
backend instead (the generic fallback; ~100x slower, see docs/benchmarks.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.scaling import SOLVER_UNITS_PER_NEWTON
from baselines.sqp_kernel import (
    STALL_ITERATIONS,
    allocate_multistart,
    force_quadratics,
    force_tolerance,
    forces_of,
    least_squares_force,
)
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.kernels.fastfield import actuation_at, source_arrays
from eddy_gym.kernels.small_linalg import quad_form
from eddy_gym.physics import convention_factor

__all__ = ["ForceAllocator", "AllocationResult", "solve_with_slsqp"]


@dataclass(frozen=True)
class AllocationResult:
    """:param currents: (n,) A; :param success: force reached (residual <= 1e-9 N or 1e-6 relative);
    :param iterations: SQP iterations over all starts; :param residual: |F(I) - F_d| (N);
    :param objective: (I - I_r)^T W (I - I_r) (A^2)"""

    currents: NDArray[np.float64]
    success: bool
    iterations: int
    residual: float
    objective: float


class ForceAllocator:
    """Force inversion for one coil system and sphere.

    :param system: coil system (the controller's nominal calibration)
    :param alpha: sphere coefficient Re(g)/2 (A m^2/T)
    :param weights: W, (n,) diagonal or (n, n); identity by default
    :param convention: force law the controller assumes (``"correct"`` or ``"paper"``)
    :param max_iter: SQP iterations per start
    :param solver: ``"kkt"`` (compiled active-set, default) or ``"qpsolvers:<backend>"``
    :param n_fallback_starts: seeded restarts tried when the warm start fails
    :param stall_iterations: a start whose steps stay below 1 uA this many iterations in a row while
        missing the force ends as failed (0: every start runs ``max_iter`` iterations)
    """

    def __init__(
        self,
        system: str | CoilSystem,
        alpha: float,
        weights: ArrayLike | None = None,
        convention: str = "correct",
        max_iter: int = 40,
        solver: str = "kkt",
        n_fallback_starts: int = 8,
        seed: int = 0,
        stall_iterations: int = STALL_ITERATIONS,
    ) -> None:
        self.system = load_system(system)
        n = self.system.n_coils
        if not np.isfinite(alpha) or alpha == 0:
            raise ValueError(f"alpha must be finite and non-zero (A m^2/T), got {alpha!r}")
        self.alpha = float(alpha)
        self.scale = convention_factor(convention) * self.alpha
        w: NDArray[np.float64]
        if weights is None:
            w = np.eye(n)
        else:
            w = np.asarray(weights, dtype=float)
            w = np.diag(w) if w.ndim == 1 else w
        if w.shape != (n, n) or not np.all(np.isfinite(w)) or np.any(np.linalg.eigvalsh((w + w.T) / 2) <= 0):
            raise ValueError(f"weights must be a positive definite {n} x {n} matrix or {n} positive values")
        self.w = np.ascontiguousarray((w + w.T) / 2)
        if solver != "kkt" and not solver.startswith("qpsolvers:"):
            raise ValueError(f"unknown solver {solver!r}; use 'kkt' or 'qpsolvers:<backend>'")
        self.solver = solver
        self.max_iter = int(max_iter)
        if (
            isinstance(stall_iterations, bool)
            or not isinstance(stall_iterations, (int, np.integer))
            or stall_iterations < 0
        ):
            raise ValueError(
                f"stall_iterations must be an integer >= 0 (0: never stop early), got {stall_iterations!r}"
            )
        self.stall_iterations = int(stall_iterations)
        self.limit = self.system.current_limit
        self.lb = np.full(n, -self.limit)
        self.ub = np.full(n, self.limit)
        self.src = source_arrays(self.system)
        rng = np.random.default_rng(seed)
        self.fallback_starts = rng.uniform(-self.limit, self.limit, (int(n_fallback_starts), n))

    def quadratics(self, position: NDArray[np.float64]) -> NDArray[np.float64]:
        """Q (3, n, n) in uN/A^2 at a position (m)."""
        a = actuation_at(position, self.src.positions, self.src.moments, self.src.coil, self.src.n_coils)
        return force_quadratics(a, self.scale * SOLVER_UNITS_PER_NEWTON)

    def force(self, position: ArrayLike, currents: ArrayLike) -> NDArray[np.float64]:
        """The force (N) this allocator's model predicts."""
        p = np.ascontiguousarray(position, dtype=float)
        return forces_of(self.quadratics(p), np.ascontiguousarray(currents, dtype=float)) / SOLVER_UNITS_PER_NEWTON

    def solve(
        self,
        position: ArrayLike,
        force: ArrayLike,
        reference: ArrayLike | None = None,
        initial: ArrayLike | None = None,
    ) -> AllocationResult:
        """Currents producing ``force`` (N) at ``position`` (m), closest to ``reference`` (A) in W.

        :param reference: I_r (default zeros)
        :param initial: warm start (default: ``reference``)
        """
        p = np.ascontiguousarray(position, dtype=float)
        fd = np.asarray(force, dtype=float) * SOLVER_UNITS_PER_NEWTON
        n = self.system.n_coils
        if p.shape != (3,) or fd.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(fd))):
            raise ValueError(f"position and force must be finite 3-vectors, got {position!r}, {force!r}")
        iref = np.zeros(n) if reference is None else np.ascontiguousarray(reference, dtype=float)
        if iref.shape != (n,) or not np.all(np.isfinite(iref)):
            raise ValueError(f"reference must be {n} finite currents (A), got {reference!r}")
        q = self.quadratics(p)
        warm = None if initial is None else np.ascontiguousarray(initial, dtype=float)
        if warm is not None and not (warm.shape == (n,) and np.all(np.isfinite(warm))):
            warm = None  # not a usable warm start: start from the reference
        if self.solver != "kkt":
            return self._solve_with_qpsolvers(q, fd, iref, warm)
        x, _, iterations, res = allocate_multistart(
            q,
            fd,
            self.w,
            iref,
            self.lb,
            self.ub,
            np.zeros(n) if warm is None else warm,
            warm is not None,
            self.fallback_starts,
            self.max_iter,
            self.stall_iterations,
        )
        return self._result(x, res <= force_tolerance(fd), iterations, res, iref)

    def _solve_with_qpsolvers(
        self,
        q: NDArray[np.float64],
        fd: NDArray[np.float64],
        iref: NDArray[np.float64],
        warm: NDArray[np.float64] | None,
    ) -> AllocationResult:
        """:func:`baselines.sqp_kernel.allocate_multistart`'s starts and best effort, each SQP's
        subproblems solved by the qpsolvers backend (forces in uN, currents in A)."""
        backend = self.solver.split(":", 1)[1]
        tol = force_tolerance(fd)
        starts = [] if warm is None else [warm]
        if np.any(iref != 0):
            starts.append(iref)
        total_iter = 0
        best_x, best_res = None, np.inf
        for k, x0 in enumerate(starts + list(self.fallback_starts)):
            if k >= len(starts) and best_x is not None and best_res <= tol:
                break
            x, ok, it, res = _sqp_qpsolvers(
                q, fd, self.w, iref, self.lb, self.ub, np.ascontiguousarray(x0), self.max_iter, tol, backend
            )
            total_iter += it
            if ok:
                return self._result(x, True, total_iter, res, iref)
            if res < best_res:
                best_x, best_res = x, res
        start = starts[0] if starts and np.any(starts[0] != 0) else best_x
        x, res = least_squares_force(q, fd, self.lb, self.ub, np.zeros(len(iref)) if start is None else start, 60)
        if not np.all(np.isfinite(x)):
            x, res = np.zeros(len(iref)), math.sqrt(fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2])
        return self._result(x, res <= tol, total_iter, res, iref)

    def _result(self, x, ok, it, res, iref) -> AllocationResult:
        d = x - iref
        return AllocationResult(x, bool(ok), int(it), float(res) / SOLVER_UNITS_PER_NEWTON, float(quad_form(d, self.w)))


def _sqp_qpsolvers(q, fd, w, iref, lb, ub, x0, max_iter, tol, backend):
    """The same SQP with each subproblem solved by a qpsolvers backend (generic fallback path)."""
    import qpsolvers

    x = np.clip(x0, lb, ub)
    lam = np.zeros(3)
    for it in range(1, max_iter + 1):
        c = forces_of(q, x) - fd
        jac = 2.0 * np.einsum("kij,j->ki", q, x)
        h = 2.0 * w + 2.0 * np.einsum("k,kij->ij", lam, q)
        vals, vecs = np.linalg.eigh(h)
        h = (vecs * np.maximum(vals, 1e-3 * np.trace(w) / len(x))) @ vecs.T
        g = 2.0 * w @ (x - iref)
        d = qpsolvers.solve_qp(h, g, A=jac, b=-c, lb=lb - x, ub=ub - x, solver=backend)
        if d is None:
            return x, False, it, float(np.linalg.norm(c))
        # multipliers from the stationarity condition, least squares
        lam = np.linalg.lstsq(jac.T, -(h @ d + g), rcond=None)[0]
        x = np.clip(x + d, lb, ub)
        res = float(np.linalg.norm(forces_of(q, x) - fd))
        if res <= tol and np.linalg.norm(d) <= 1e-7 * (1 + np.linalg.norm(x)):
            return x, True, it, res
    res = float(np.linalg.norm(forces_of(q, x) - fd))
    return x, res <= tol, max_iter, res


def solve_with_slsqp(
    system: CoilSystem,
    alpha: float,
    position: ArrayLike,
    force: ArrayLike,
    reference: ArrayLike,
    initial: ArrayLike,
    max_iter: int = 100,
) -> tuple[NDArray[np.float64], float]:
    """The same problem with scipy's SLSQP (numpy force model, analytic Jacobians, actuation once per
    solve): the reference the allocator is benchmarked and tested against.  Returns (currents, residual N)."""
    from scipy.optimize import minimize

    from eddy_gym.calibration.system import force_jacobian_from_actuation
    from eddy_gym.physics import induced_force

    a = system.actuation(np.asarray(position, dtype=float))
    fd = np.asarray(force, dtype=float)
    ref = np.asarray(reference, dtype=float)
    lim = system.current_limit

    def f(i):
        bg = a @ i
        return induced_force(bg[:3], bg[3:], alpha)

    res = minimize(
        lambda i: (i - ref) @ (i - ref),
        np.asarray(initial, dtype=float),
        jac=lambda i: 2 * (i - ref),
        method="SLSQP",
        bounds=[(-lim, lim)] * system.n_coils,
        constraints=[
            {
                "type": "eq",
                "fun": lambda i: (f(i) - fd) * SOLVER_UNITS_PER_NEWTON,
                "jac": lambda i: force_jacobian_from_actuation(a, i, alpha) * SOLVER_UNITS_PER_NEWTON,
            }
        ],
        options={"maxiter": max_iter, "ftol": 1e-12},
    )
    return res.x, float(np.linalg.norm(f(res.x) - fd))
