"""Open-loop stable islands: currents that hold the sample with a magnetic restoring force in every direction.

At a point p the currents I with ``F(p, I) = F_d`` form a continuum; those
with ``dF/dp`` negative definite are open-loop stable.  An **island** is a
local maximum of the stability margin ``-max eig(dF/dp)`` over that set
(see docs/baselines.md).  We find them by maximising ``t`` subject to
``F(I) = F_d`` and ``eig_j(dF/dp) <= -t`` with SLSQP from seeded random starts,
with analytic Jacobians: ``F_k = I^T Q_k I`` and ``dF/dp = sum_cd I_c I_d M_cd``
are quadratic in I (``M_cd`` from the per-coil field, gradient and Hessian),
and ``d eig_j / dI = v_j^T (dK/dI) v_j``.  ``I`` and ``-I`` give the same force
and stiffness and count as one island.

The result is made a function of the inputs alone, not of the BLAS library's threads or
kernels: the search runs on one BLAS thread (SLSQP's LAPACK calls split their sums by
thread), each island's currents are rounded to :data:`CURRENT_DECIMALS` decimals of an ampere
(SLSQP converges to ~1e-8 A, so its last bits vary with the kernels) and put back onto the
force by fixed-order Newton steps, and islands of equal
margin (the array's symmetries make several) are ordered by their currents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from baselines.scaling import SOLVER_UNITS_PER_N_PER_M, SOLVER_UNITS_PER_NEWTON
from baselines.sqp_kernel import force_quadratics, project_to_force
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.kernels.fastfield import actuation_at, field_gradient_hessian_at, source_arrays
from eddy_gym.physics import convention_factor

__all__ = [
    "Island",
    "stable_islands",
    "StabilityModel",
    "canonical_sign",
    "maximise_margin",
    "CURRENT_DECIMALS",
    "MARGIN_DECIMALS",
    "round_onto_force",
]

CURRENT_DECIMALS = 4
"""Island (and open-loop plan) currents are rounded to 1e-4 A (far below any driver's resolution,
far above SLSQP's run-to-run scatter of ~1e-8 A), then put back onto the force exactly."""

MARGIN_DECIMALS = 9
"""Margins equal to 1e-9 N/m rank as equal; such islands are ordered by their currents."""


@dataclass(frozen=True)
class Island:
    """:param currents: (n,) A, sign-canonical; :param stiffness: eigenvalues of dF/dp, ascending (N/m);
    :param margin: -max eigenvalue (N/m), > 0; :param residual: |F - F_d| (N)"""

    currents: NDArray[np.float64]
    stiffness: NDArray[np.float64]
    margin: float
    residual: float


def canonical_sign(currents: NDArray[np.float64], tol: float = 1.0) -> NDArray[np.float64]:
    """I or -I, whichever has its first component with |I_c| > tol (A) positive."""
    big = np.nonzero(np.abs(currents) > tol)[0]
    k = int(big[0]) if len(big) else int(np.argmax(np.abs(currents)))
    return currents if currents[k] >= 0 else -currents


class StabilityModel:
    """Force and stiffness at one point as quadratic forms in the currents (uN, mN/m)."""

    def __init__(self, system: CoilSystem, position: ArrayLike, alpha: float, convention: str = "correct") -> None:
        src = source_arrays(system)
        self.limit = float(system.current_limit)
        p = np.ascontiguousarray(position, dtype=float)
        scale = convention_factor(convention) * alpha
        a = actuation_at(p, src.positions, src.moments, src.coil, src.n_coils)
        self.q = force_quadratics(a, scale * SOLVER_UNITS_PER_NEWTON)  # (3, n, n)
        b, g, h = field_gradient_hessian_at(p, src.positions, src.moments, src.coil, src.n_coils)
        # K = s alpha (G^T G + sum_i B_i H_i), G and B linear in I: K = sum_cd I_c I_d M_cd
        gtg = np.einsum("ikc,ild->cdkl", g, g)
        bh = np.einsum("ic,ikld->cdkl", b, h)
        m = scale * SOLVER_UNITS_PER_N_PER_M * (gtg + bh)
        self.m = 0.5 * (m + m.transpose(1, 0, 2, 3))  # (n, n, 3, 3), symmetric in (c, d)

    def force(self, i: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.einsum("kcd,c,d->k", self.q, i, i)

    def force_jac(self, i: NDArray[np.float64]) -> NDArray[np.float64]:
        return 2.0 * np.einsum("kcd,d->kc", self.q, i)

    def stiffness(self, i: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.einsum("cdkl,c,d->kl", self.m, i, i)

    def eig_and_jac(self, i: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        vals, vecs = np.linalg.eigh(self.stiffness(i))
        dk = 2.0 * np.einsum("cdkl,d->ckl", self.m, i)  # dK/dI_c
        jac = np.einsum("kj,ckl,lj->jc", vecs, dk, vecs)  # (3 eigenvalues, n)
        return vals, jac


def maximise_margin(
    model: StabilityModel, fd: NDArray[np.float64], x0: NDArray[np.float64], limit: float, maxiter: int = 100
):
    """SLSQP from ``x0 = [I, t]``: maximise the margin t (mN/m) s.t. F(I) = fd (uN) and eig(dF/dp) <= -t."""
    n = len(x0) - 1  # currents, then the margin t

    def eq(x):
        return model.force(x[:n]) - fd

    def eq_jac(x):
        return np.hstack([model.force_jac(x[:n]), np.zeros((3, 1))])

    def ineq(x):
        vals, _ = model.eig_and_jac(x[:n])
        return -vals - x[n]

    def ineq_jac(x):
        _, jac = model.eig_and_jac(x[:n])
        return np.hstack([-jac, -np.ones((3, 1))])

    res = minimize(
        lambda x: -x[n],
        x0,
        jac=lambda x: np.r_[np.zeros(n), -1.0],
        method="SLSQP",
        bounds=[(-limit, limit)] * n + [(None, None)],
        constraints=[{"type": "eq", "fun": eq, "jac": eq_jac}, {"type": "ineq", "fun": ineq, "jac": ineq_jac}],
        options={"maxiter": maxiter, "ftol": 1e-10},
    )
    return res


def stable_islands(
    system: str | CoilSystem,
    position: ArrayLike,
    force: ArrayLike,
    alpha: float,
    convention: str = "correct",
    n_starts: int = 64,
    seed: int = 0,
    distinct_tol: float = 1.0,
) -> list[Island]:
    """The distinct open-loop stable islands at ``position`` (m) for a required magnetic ``force`` (N).

    E.g. ``force = (0, 0, weight)`` to hold a sample of that effective weight.

    :param n_starts: seeded random starts of the margin maximisation
    :param distinct_tol: islands closer than this (A, max-norm, after sign canonicalisation) are one
    :return: islands sorted by margin, largest first (empty if none is stable)
    """
    system = load_system(system)
    model = StabilityModel(system, position, alpha, convention)
    fd = np.asarray(force, dtype=float) * SOLVER_UNITS_PER_NEWTON
    limit = system.current_limit
    rng = np.random.default_rng(seed)
    found: list[Island] = []
    with threadpool_limits(limits=1):
        for _ in range(int(n_starts)):
            x0 = np.r_[rng.uniform(-limit, limit, system.n_coils), 0.0]
            res = maximise_margin(model, fd, x0, limit)
            if not res.success:
                continue
            island = _island(model, fd, res.x[: system.n_coils])
            if island is None:
                continue
            for k, other in enumerate(found):
                if np.abs(other.currents - island.currents).max() < distinct_tol:
                    if island.margin > other.margin:
                        found[k] = island
                    break
            else:
                found.append(island)
    return sorted(found, key=lambda isl: (-round(isl.margin, MARGIN_DECIMALS), tuple(isl.currents)))


def round_onto_force(
    model: StabilityModel, fd: NDArray[np.float64], currents: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``currents`` (A) rounded to :data:`CURRENT_DECIMALS`, then moved back onto ``F = fd`` (uN)
    by fixed-order Newton steps: the force stays exact, and the result depends on the rounded
    currents alone."""
    limit = np.full(len(currents), model.limit)
    rounded = np.round(np.asarray(currents, dtype=float), CURRENT_DECIMALS) + 0.0  # + 0.0: no negative zeros
    return project_to_force(model.q, rounded, np.ascontiguousarray(fd, dtype=float), -limit, limit, 3)


def _island(model: StabilityModel, fd: NDArray[np.float64], currents: NDArray[np.float64]) -> Island | None:
    """The island at ``currents`` (A), sign-canonical and rounded, if it holds ``fd`` (uN) stably."""
    i = round_onto_force(model, fd, canonical_sign(currents))
    resid = math.hypot(*(model.force(i) - fd)) / SOLVER_UNITS_PER_NEWTON
    if resid > max(1e-9, 1e-6 * math.hypot(*fd) / SOLVER_UNITS_PER_NEWTON):
        return None
    eig = np.linalg.eigvalsh(model.stiffness(i)) / SOLVER_UNITS_PER_N_PER_M
    if eig.max() >= 0:
        return None
    return Island(currents=i, stiffness=eig, margin=float(-eig.max()), residual=resid)
