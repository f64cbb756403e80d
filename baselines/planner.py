"""Open-loop current plan along a trajectory: islands strung together by continuation.

Start from the stiffest island at the trajectory's start; at each plan point
``p_j`` (every ``step`` s) solve

    min |I - I_{j-1}|^2   s.t.   F(p_j, I) = (0, 0, W),   eig(dF/dp) <= -margin,   |I| <= I_max

warm-started from the previous solution (SLSQP, analytic Jacobians), so the
currents move continuously and stay at least ``margin`` (N/m) stable.  Where
the margin cannot be kept the plan maximises it instead and records the
lower value.  The margin matters: with ~1 mN/m a 10% weight error moves the
equilibrium by ~6 mm and loses the sample; several mN/m hold it
(docs/results.md).  Plans are cached per (system, trajectory, parameters).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from baselines.islands import StabilityModel, maximise_margin, stable_islands
from eddy_gym.calibration import CoilSystem
from eddy_gym.trajectories import Trajectory

__all__ = ["CurrentPlan", "plan_open_loop"]

_UN, _MN = 1e6, 1e3
_CACHE: dict[str, CurrentPlan] = {}


@dataclass(frozen=True)
class CurrentPlan:
    """Open-loop currents (A) at ``times`` (s), linearly interpolated between; margins in N/m."""

    times: NDArray[np.float64]
    currents: NDArray[np.float64]
    margins: NDArray[np.float64]

    def at(self, t: float) -> NDArray[np.float64]:
        """Planned currents (A) at time t (s), held after the end."""
        t = float(np.clip(t, self.times[0], self.times[-1]))
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        s = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        return (1 - s) * self.currents[k] + s * self.currents[k + 1]

    @property
    def min_margin(self) -> float:
        return float(self.margins.min())


def _key(system: CoilSystem, traj: Trajectory, *params: float) -> str:
    h = hashlib.sha1()
    for arr in (
        system.source_positions,
        system.source_moments,
        traj.times,
        traj.waypoints,
        np.array(params, dtype=float),
    ):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(traj.name.encode())
    return h.hexdigest()


def _continue(model: StabilityModel, fd, prev, margin, limit):
    n = len(prev)
    mm = margin * _MN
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
    weight: float = 56e-6,
    margin: float = 5e-3,
    step: float = 0.2,
    convention: str = "correct",
    start: NDArray[np.float64] | None = None,
) -> CurrentPlan:
    """Plan stable open-loop currents along ``trajectory``.

    :param alpha: sphere coefficient (A m^2/T); :param weight: effective weight to hold (N)
    :param margin: required stability margin (N/m); :param step: plan spacing (s)
    :param start: starting currents (default: the stiffest island at the trajectory start)
    """
    key = _key(system, trajectory, alpha, weight, margin, step, float(convention == "paper"))
    if start is None and key in _CACHE:
        return _CACHE[key]
    fd = np.array([0.0, 0.0, weight]) * _UN
    limit = system.current_limit
    times = np.unique(np.r_[np.arange(0.0, trajectory.duration, step), trajectory.duration])
    points = trajectory.position(times)
    if start is None:
        islands = stable_islands(system, points[0], fd / _UN, alpha, convention)
        if not islands:
            raise ValueError(f"no open-loop stable island at the start {np.round(points[0] * 1e3, 2).tolist()} mm")
        start = islands[0].currents
    prev = np.asarray(start, dtype=float)
    currents, margins = [], []
    for p in points:
        model = StabilityModel(system, p, alpha, convention)
        res = _continue(model, fd, prev, margin, limit)
        ok = res.success and np.linalg.norm(model.force(res.x) - fd) < 1e-3
        i = res.x if ok else None
        if i is None or np.linalg.eigvalsh(model.stiffness(i)).max() > -0.999 * margin * _MN:
            alt = maximise_margin(model, fd, np.r_[prev, 0.0], limit)
            i = alt.x[: len(prev)]
        currents.append(i)
        margins.append(-np.linalg.eigvalsh(model.stiffness(i)).max() / _MN)
        prev = i
    plan = CurrentPlan(times, np.array(currents), np.array(margins))
    _CACHE[key] = plan
    return plan
