"""Open-loop current plan along a trajectory: islands strung together by continuation.

Start from the stiffest island at the trajectory's start; at each plan point
``p_j`` (every ``step`` s) solve

    min |I - I_{j-1}|^2   s.t.   F(p_j, I) = (0, 0, W),   eig(dF/dp) <= -margin,   |I| <= I_max

warm-started from the previous solution (SLSQP, analytic Jacobians), so the
currents move continuously and stay at least ``margin`` (N/m) stable.  Where
the margin cannot be kept the plan maximises it instead (the island search's
compiled SQP, :func:`baselines.margin_kernel.margin_sqp`) and records the
lower value.  The margin matters: with ~1 mN/m a 10% weight error moves the
equilibrium by ~6 mm and loses the sample; several mN/m hold it
(docs/results.md).

Plans from the default start are cached, least recently used first out, at
most ``CACHE_SIZE`` of them, keyed by everything a plan depends on: the
system's sources (positions, moments, the coil each belongs to), its current
limit, the trajectory (name, times, waypoints, profile) and the parameters.
Plans from an explicit ``start`` are not cached: such a start is a measured or
previous state that rarely recurs bit for bit, and storing those plans would
only push out the reusable default ones.  Plans are read-only, so a caller
cannot change what a later call gets.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from baselines.islands import (
    StabilityModel,
    array_key,
    round_onto_force,
    stable_islands,
    system_key,
)
from baselines.margin_kernel import MAX_ITERATIONS, margin_sqp
from baselines.scaling import SOLVER_UNITS_PER_N_PER_M, SOLVER_UNITS_PER_NEWTON
from eddy_gym.calibration import CoilSystem
from eddy_gym.plant.sample import SphereSample
from eddy_gym.tasks.trajectories import TRAJECTORIES, Trajectory, make_trajectory

__all__ = ["CurrentPlan", "plan_open_loop", "plannable_trajectory"]

CACHE_SIZE = 32
"""Most default-start plans kept in the cache."""
_CacheKey = tuple[object, ...]
_CACHE: OrderedDict[_CacheKey, CurrentPlan] = OrderedDict()


@dataclass(frozen=True)
class CurrentPlan:
    """Open-loop currents (A) at ``times`` (s), linearly interpolated between; margins in N/m.

    The arrays are read-only copies of those given.
    """

    times: NDArray[np.float64]
    currents: NDArray[np.float64]
    margins: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("times", "currents", "margins"):
            arr = np.array(getattr(self, name), dtype=float)  # a copy: the caller's array stays theirs
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    def at(self, t: float) -> NDArray[np.float64]:
        """Planned currents (A) at time t (s), held after the end."""
        t = float(np.clip(t, self.times[0], self.times[-1]))
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        s = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        return (1 - s) * self.currents[k] + s * self.currents[k + 1]

    @property
    def min_margin(self) -> float:
        return float(self.margins.min())


def plannable_trajectory(system: CoilSystem, trajectory: str | Trajectory | None) -> Trajectory | None:
    """The trajectory a policy can plan ahead for: ``trajectory`` itself, the named one over the
    system's workspace, or None for ``None`` and ``"random"`` (not known ahead: the policy follows
    the observed reference)."""
    if trajectory is None or isinstance(trajectory, Trajectory):
        return trajectory
    if trajectory not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {trajectory!r}; choose one of {sorted(TRAJECTORIES)}")
    if trajectory == "random":
        return None
    # a workspace of None is passed on as before (make_trajectory fails on it)
    return make_trajectory(trajectory, cast("ArrayLike", system.workspace))


def _key(system: CoilSystem, traj: Trajectory, convention: str, *params: float) -> _CacheKey:
    """Everything a default-start plan depends on, exactly (no hashing collisions)."""
    return (
        *system_key(system),
        traj.name,
        array_key(traj.times),
        array_key(traj.waypoints),
        tuple(traj.profile),
        convention,
        tuple(float(p) for p in params),
    )


def _continue(model: StabilityModel, fd, prev, margin, limit):
    n = len(prev)
    mm = margin * SOLVER_UNITS_PER_N_PER_M
    cons = [
        {"type": "eq", "fun": lambda i: model.force(i) - fd, "jac": model.force_jac},
        {"type": "ineq", "fun": lambda i: -model.eig_and_jac(i)[0] - mm, "jac": lambda i: -model.eig_and_jac(i)[1]},
    ]
    res = minimize(
        lambda i: float((i - prev) @ (i - prev)),
        prev.copy(),
        jac=lambda i: 2 * (i - prev),
        method="SLSQP",
        bounds=[(-limit, limit)] * n,
        constraints=cons,
        options={"maxiter": 100, "ftol": 1e-12},
    )
    return res


def plan_open_loop(
    system: CoilSystem,
    trajectory: Trajectory,
    alpha: float,
    weight: float = SphereSample().weight,
    margin: float = 5e-3,
    step: float = 0.2,
    convention: str = "correct",
    start: NDArray[np.float64] | None = None,
) -> CurrentPlan:
    """Plan stable open-loop currents along ``trajectory``.

    :param alpha: sphere coefficient (A m^2/T); :param weight: effective weight to hold (N)
    :param margin: required stability margin (N/m); :param step: plan spacing (s)
    :param start: starting currents (default: the stiffest island at the trajectory start);
        plans from an explicit start are computed afresh and not cached
    :return: the plan, read-only (the cached object itself for a repeated default-start call)
    """
    key = _key(system, trajectory, convention, alpha, weight, margin, step) if start is None else None
    if key is not None and key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    fd = np.array([0.0, 0.0, weight]) * SOLVER_UNITS_PER_NEWTON
    limit = system.current_limit
    times = np.unique(np.r_[np.arange(0.0, trajectory.duration, step), trajectory.duration])
    points = trajectory.position(times)
    if start is None:
        islands = stable_islands(system, points[0], fd / SOLVER_UNITS_PER_NEWTON, alpha, convention, warm=False)
        if not islands:
            raise ValueError(f"no open-loop stable island at the start {np.round(points[0] * 1e3, 2).tolist()} mm")
        start = islands[0].currents
    prev = np.asarray(start, dtype=float)
    currents, margins = [], []
    with threadpool_limits(limits=1):  # one BLAS thread and rounded currents: the plan of these inputs alone
        for p in points:
            model = StabilityModel(system, p, alpha, convention)
            res = _continue(model, fd, prev, margin, limit)
            # judged by its force, not SLSQP's status: at ftol 1e-12 its iteration limit is a knife edge
            ok = bool(np.all(np.isfinite(res.x))) and math.hypot(*(model.force(res.x) - fd)) < 1e-3
            i = res.x if ok else None
            if i is None or np.linalg.eigvalsh(model.stiffness(i)).max() > -0.999 * margin * SOLVER_UNITS_PER_N_PER_M:
                alt = np.empty(len(prev) + 1)
                margin_sqp(model.q, model.m, fd, np.r_[prev, 0.0], float(limit), MAX_ITERATIONS, alt)
                i = alt[: len(prev)]
            i = round_onto_force(model, fd, i)
            currents.append(i)
            margins.append(-np.linalg.eigvalsh(model.stiffness(i)).max() / SOLVER_UNITS_PER_N_PER_M)
            prev = i
    plan = CurrentPlan(times, np.array(currents), np.array(margins))
    if key is not None:
        _CACHE[key] = plan
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return plan
