"""Open-loop stable islands: currents that hold the sample with a magnetic restoring force in every direction.

At a point p the currents I with ``F(p, I) = F_d`` form a continuum; those
with ``dF/dp`` negative definite are open-loop stable.  An **island** is a
local maximum of the stability margin ``-max eig(dF/dp)`` over that set
(see docs/baselines.md).  We find them by maximising ``t`` subject to
``F(I) = F_d`` and ``eig_j(dF/dp) <= -t`` from seeded random starts, with a
compiled SQP of our own (:mod:`baselines.margin_kernel`) and analytic
Jacobians: ``F_k = I^T Q_k I`` and ``dF/dp = sum_cd I_c I_d M_cd`` are
quadratic in I (``M_cd`` from the per-coil field, gradient and Hessian), and
``d eig_j / dI = v_j^T (dK/dI) v_j``.  ``I`` and ``-I`` give the same force
and stiffness and count as one island.  :func:`maximise_margin` is the same
maximisation with scipy's SLSQP, an independent reference (about 10x slower).

The result is a function of the inputs alone: the compiled search sums in a fixed order and calls
no BLAS, each island's currents are rounded to :data:`CURRENT_DECIMALS` decimals of an ampere
(the margin is flat to second order at its maximum, so any solver leaves the currents uncertain
far below that unit) and put back onto the force by fixed-order Newton steps, and islands of equal
margin (the array's symmetries make several) are ordered by their currents.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from baselines.margin_kernel import MAX_ITERATIONS, island_candidates, stiffness_of
from baselines.scaling import SOLVER_UNITS_PER_N_PER_M, SOLVER_UNITS_PER_NEWTON
from baselines.sqp_kernel import force_quadratics, project_to_force
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.kernels.fastfield import actuation_at, field_gradient_hessian_at, source_arrays
from eddy_gym.kernels.small_linalg import sym_eigh
from eddy_gym.physics import convention_factor

__all__ = [
    "Island",
    "IslandSearch",
    "stable_islands",
    "WARM_RADIUS_M",
    "WARM_RANDOM_STARTS",
    "StabilityModel",
    "canonical_sign",
    "maximise_margin",
    "CURRENT_DECIMALS",
    "MARGIN_DECIMALS",
    "round_onto_force",
    "array_key",
    "system_key",
]

CURRENT_DECIMALS = 4
"""Island (and open-loop plan) currents are rounded to 1e-4 A (far below any driver's resolution,
above the ~1e-6-1e-5 A to which any solver pins the flat maximum of the margin), then put back onto
the force exactly."""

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
        self.m = np.ascontiguousarray(0.5 * (m + m.transpose(1, 0, 2, 3)))  # (n, n, 3, 3), symmetric in (c, d)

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
    """SLSQP from ``x0 = [I, t]``: maximise the margin t (mN/m) s.t. F(I) = fd (uN) and eig(dF/dp) <= -t.

    scipy's solver on the problem :func:`baselines.margin_kernel.margin_sqp` solves compiled: the
    reference the tests check the search against.  Its last bits depend on the BLAS library: call
    it on one BLAS thread where that matters."""
    n = len(x0) - 1  # currents, then the margin t

    def eq(x):
        return model.force(x[:n]) - fd

    def eq_jac(x):
        return np.hstack([model.force_jac(x[:n]), np.zeros((3, 1))])

    memo: dict[bytes, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    def eig_and_jac(i: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        # SLSQP asks for the constraint and its Jacobian at the same point: decompose once
        key = i.tobytes()
        if key not in memo:
            memo.clear()
            memo[key] = model.eig_and_jac(i)
        return memo[key]

    def ineq(x):
        vals, _ = eig_and_jac(x[:n])
        return -vals - x[n]

    def ineq_jac(x):
        _, jac = eig_and_jac(x[:n])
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


WARM_RADIUS_M = 5e-3
"""A search within this distance (m) of the last one starts from the last islands (a warm search)."""
WARM_RANDOM_STARTS = 4
"""Random starts a warm search adds to the remembered islands (the first of the cold search's)."""
MEMORY_SIZE = 8
"""Most (system, alpha, convention, search settings) whose last islands :func:`stable_islands` keeps."""


class IslandSearch:
    """Stable-island search at one system and sphere coefficient that remembers its last answer.

    A search at a point within ``warm_radius`` (m) of the last one, for the same force, starts
    the SQP from each of the last islands (a continuation: a few iterations each) and from the
    first ``warm_starts`` of the cold search's random starts; any other search is cold
    (``n_starts`` seeded random starts).  The answer is then a function of this object's call
    history as well as of its inputs: a warm search finds the islands that continue the last
    ones, which a cold search of 64 starts sometimes misses, and may miss an island that has just
    appeared, which a cold search finds by chance (docs/baselines.md measures both along the
    cube).  Code whose numbers must depend on its inputs alone (a trial's start) calls
    :func:`stable_islands`, which searches cold unless asked with ``warm=True``.

    :param system: coil system; :param alpha: sphere coefficient (A m^2/T)
    :param n_starts, seed: the cold search's seeded random starts
    :param distinct_tol: islands closer than this (A, max-norm, sign-canonical) are one
    :param warm_radius: (m); :param warm_starts: random starts a warm search adds
    """

    def __init__(
        self,
        system: str | CoilSystem,
        alpha: float,
        convention: str = "correct",
        n_starts: int = 64,
        seed: int = 0,
        distinct_tol: float = 1.0,
        warm_radius: float = WARM_RADIUS_M,
        warm_starts: int = WARM_RANDOM_STARTS,
    ) -> None:
        self.system = load_system(system)
        self.alpha = float(alpha)
        self.convention = convention
        self.n_starts = int(n_starts)
        self.seed = int(seed)
        self.distinct_tol = float(distinct_tol)
        self.warm_radius = float(warm_radius)
        self.warm_starts = int(warm_starts)
        self._starts = _random_starts(self.system.n_coils, float(self.system.current_limit), self.n_starts, self.seed)
        self._last: tuple[NDArray[np.float64], NDArray[np.float64], list[Island]] | None = None
        self.last_was_warm = False
        """Whether the last call was a warm search."""

    def forget(self) -> None:
        """Drop the remembered islands: the next search is cold."""
        self._last = None

    def __call__(self, position: ArrayLike, force: ArrayLike) -> list[Island]:
        """The islands at ``position`` (m) for ``force`` (N), sorted by margin, largest first."""
        p = np.array(position, dtype=float).reshape(3)
        f = np.array(force, dtype=float).reshape(3)
        last = self._last
        warm = (
            last is not None
            and bool(last[2])
            and np.array_equal(f, last[1])
            and math.hypot(*(p - last[0])) <= self.warm_radius  # not BLAS's norm: the same answer on every kernel
        )
        model = StabilityModel(self.system, p, self.alpha, self.convention)
        fd = f * SOLVER_UNITS_PER_NEWTON
        limit = self.system.current_limit
        if warm:
            assert last is not None
            seeds = np.array([_warm_start(model, isl.currents) for isl in last[2]])
            found = _search(model, fd, limit, np.vstack([seeds, self._starts[: self.warm_starts]]), self.distinct_tol)
            if not found:  # every remembered island is gone: look everywhere
                warm = False
        if not warm:
            found = _search(model, fd, limit, self._starts, self.distinct_tol)
        self.last_was_warm = warm
        self._last = (p, f, found)
        return list(found)


_MEMORY: OrderedDict[tuple[object, ...], IslandSearch] = OrderedDict()


def stable_islands(
    system: str | CoilSystem,
    position: ArrayLike,
    force: ArrayLike,
    alpha: float,
    convention: str = "correct",
    n_starts: int = 64,
    seed: int = 0,
    distinct_tol: float = 1.0,
    warm: bool = False,
) -> list[Island]:
    """The distinct open-loop stable islands at ``position`` (m) for a required magnetic ``force`` (N).

    E.g. ``force = (0, 0, weight)`` to hold a sample of that effective weight.

    :param n_starts: seeded random starts of the margin maximisation
    :param distinct_tol: islands closer than this (A, max-norm, after sign canonicalisation) are one
    :param warm: ``False`` (default): a cold search, whose answer depends on the arguments alone
        (memory neither read nor written; about 10-30 ms on one core); ``True``: remember the
        islands per system and settings, and start a search within :data:`WARM_RADIUS_M` of the
        last one from them (:class:`IslandSearch`: a continuation of the last islands)
    :return: islands sorted by margin, largest first (empty if none is stable)
    """
    system = load_system(system)
    if not warm:
        return IslandSearch(system, alpha, convention, n_starts, seed, distinct_tol)(position, force)
    key = (*system_key(system), float(alpha), convention, int(n_starts), int(seed), float(distinct_tol))
    search = _MEMORY.get(key)
    if search is None:
        search = _MEMORY[key] = IslandSearch(system, alpha, convention, n_starts, seed, distinct_tol)
    _MEMORY.move_to_end(key)
    while len(_MEMORY) > MEMORY_SIZE:
        _MEMORY.popitem(last=False)
    return search(position, force)


def array_key(arr: NDArray[np.generic]) -> tuple[object, ...]:
    """An exact, hashable key of an array's values (dtype, shape, bytes): no hashing collisions."""
    a = np.ascontiguousarray(arr)
    return (a.dtype.str, a.shape, a.tobytes())


def system_key(system: CoilSystem) -> tuple[object, ...]:
    """Everything of a coil system that islands and plans depend on, exactly: its sources
    (positions, moments, the coil each belongs to), its number of coils and its current limit."""
    return (
        array_key(system.source_positions),
        array_key(system.source_moments),
        array_key(system.source_coil),
        system.n_coils,
        float(system.current_limit),
    )


@functools.lru_cache(maxsize=16)
def _random_starts(n_coils: int, limit: float, n_starts: int, seed: int) -> NDArray[np.float64]:
    """The cold search's starts (n_starts, n_coils + 1): uniform currents (A), margin 0 (read-only)."""
    rng = np.random.default_rng(seed)
    starts = np.array([np.r_[rng.uniform(-limit, limit, n_coils), 0.0] for _ in range(int(n_starts))])
    starts = starts.reshape(int(n_starts), n_coils + 1)
    starts.flags.writeable = False
    return starts


def _eigenvalues(model: StabilityModel, currents: NDArray[np.float64]) -> NDArray[np.float64]:
    """The stiffness's eigenvalues (mN/m, ascending) at ``currents`` (A), by the compiled Jacobi
    solver: the same bits on every BLAS library."""
    return sym_eigh(stiffness_of(model.m, np.ascontiguousarray(currents, dtype=float)))[0]


def _warm_start(model: StabilityModel, currents: NDArray[np.float64]) -> NDArray[np.float64]:
    """A start from an island's currents (A), with the margin (mN/m) they have here."""
    return np.r_[currents, -_eigenvalues(model, currents).max()]


def _search(
    model: StabilityModel, fd: NDArray[np.float64], limit: float, starts: NDArray[np.float64], distinct_tol: float
) -> list[Island]:
    """The distinct islands the compiled SQP reaches from ``starts`` (k, n + 1; [I, t] each), sorted
    by margin, then currents."""
    if len(starts) == 0:
        return []
    n = starts.shape[1] - 1
    ends, converged = island_candidates(model.q, model.m, fd, starts, limit, MAX_ITERATIONS)
    return _merged((_island(model, fd, x[:n]) for x, ok in zip(ends, converged, strict=True) if ok), distinct_tol)


def _merged(islands: Iterable[Island | None], distinct_tol: float) -> list[Island]:
    """The distinct ``islands`` (None: a start that found none), the stiffer of any two closer than
    ``distinct_tol`` (A, max-norm), in the order of :func:`_search`: by margin, then currents."""
    found: list[Island] = []
    for island in islands:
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
    eig = _eigenvalues(model, i) / SOLVER_UNITS_PER_N_PER_M
    if eig.max() >= 0:
        return None
    i.flags.writeable = False  # remembered by the warm search: no caller may change it
    eig.flags.writeable = False
    return Island(currents=i, stiffness=eig, margin=float(-eig.max()), residual=resid)
