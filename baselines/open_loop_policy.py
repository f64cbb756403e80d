"""The stable-island open-loop controller as a policy: currents from a plan or from islands found
online, never from the measured position."""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from baselines.batched_policy import BatchedPolicy
from baselines.islands import IslandSearch
from baselines.nominal import NominalModel
from baselines.planner import CurrentPlan, plan_open_loop, plannable_trajectory
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.tasks.trajectories import Trajectory

__all__ = ["OpenLoopPolicy", "REPLAN_MODES"]

REPLAN_MODES = ("plan", "online")
"""``plan``: the whole path planned at construction; ``online``: islands searched as the reference comes."""


class _OpenLoopController:
    """One row of :class:`OpenLoopPolicy`: the plan's currents at the observation's time."""

    def __init__(self, plan: CurrentPlan) -> None:
        self.plan = plan

    def reset(self, d: dict[str, NDArray[np.float64]]) -> None:
        """Nothing to restart: the plan is by time."""

    def act(self, d: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """The planned currents (A) at the time (s) of one decoded observation ``d``."""
        return self.plan.at(float(d["time"]))


class _OnlineIslandController:
    """One row of the online open-loop policy: every ``period`` s, the island at the reference one
    period ahead (``ref_pos + ref_vel * period``) that continues the last one; the currents ramp
    linearly to it over the period, as the plan's interpolate between its points.

    Each row has its own :class:`IslandSearch`, restarted cold at each episode start, so a trial's
    currents depend on its own observations alone (not on the batch or the rows before it).
    """

    def __init__(
        self, system: CoilSystem, alpha: float, force: NDArray[np.float64], convention: str, period: float, dt: float
    ) -> None:
        self.system = system
        self.tolerance = 0.25 * dt  # the observation's time is float32: a replan due now is not a step late
        self.force = force
        self.period = period
        self.search = IslandSearch(system, alpha, convention)
        self.target = np.zeros(system.n_coils)
        self.ramp_from = np.zeros(system.n_coils)
        self.ramp_start = 0.0
        self.next_replan = 0.0
        self.started = False
        self.replan_seconds: list[float] = []
        """Wall time (s) of each replan of this episode: the island search and the choice."""

    def reset(self, d: dict[str, NDArray[np.float64]]) -> None:
        """Start an episode: nothing of the last one is kept (the islands, the ramp, the timings)."""
        self.search.forget()
        self.started = False
        self.target = np.zeros(self.system.n_coils)
        self.ramp_from = np.zeros(self.system.n_coils)
        self.ramp_start = float(d["time"])
        self.next_replan = float(d["time"])
        self.replan_seconds = []

    def _currents_at(self, t: float) -> NDArray[np.float64]:
        s = min(max((t - self.ramp_start) / self.period, 0.0), 1.0)
        return (1.0 - s) * self.ramp_from + s * self.target

    def act(self, d: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """The currents (A) for one decoded observation ``d`` (its time and reference only)."""
        t = float(d["time"])
        if t >= self.next_replan - self.tolerance:
            self._replan(t, np.asarray(d["ref_pos"], dtype=float), np.asarray(d["ref_vel"], dtype=float))
        return self._currents_at(t)

    def _replan(self, t: float, ref_pos: NDArray[np.float64], ref_vel: NDArray[np.float64]) -> None:
        t0 = time.perf_counter()
        now = self._currents_at(t) if self.started else None
        ahead = ref_pos + ref_vel * self.period if self.started else ref_pos
        islands = self.search(ahead, self.force)
        if islands:
            if now is None:
                choice = islands[0].currents  # the stiffest, as the plan starts
            else:
                # the nearest island to where the currents are heading, with the sign (I or -I:
                # the same force and stiffness) nearer to it
                candidates = [s * isl.currents for isl in islands for s in (1.0, -1.0)]
                dist = [float(np.abs(c - self.target).max()) for c in candidates]
                choice = candidates[int(np.argmin(dist))]
            self.ramp_from = choice if now is None else now
            self.target = choice
            self.started = True
        elif now is not None:  # no island here: hold the currents and look again next period
            self.ramp_from = self.target = now
        # (no island at the episode start: zero currents until one is found)
        self.ramp_start = t
        # the next point of the grid k * period after now: a late step does not start a run of replans
        behind = max(math.ceil((t + self.tolerance - self.next_replan) / self.period), 1)
        self.next_replan += behind * self.period
        self.replan_seconds.append(time.perf_counter() - t0)


class OpenLoopPolicy(BatchedPolicy):
    """The stable-island open-loop controller: currents from islands, measurements ignored.

    :param system: coil system; :param trajectory: name or Trajectory (``replan="plan"``: planned
        at construction; ``"online"``: any trajectory, ``"random"`` or None included, since the
        policy follows the observed reference)
    :param margin: stability margin of the plan (N/m; the online islands are each the stiffest
        locally); :param weight: weight it assumes (N)
    :param replan: ``"plan"`` (default) or ``"online"`` (:data:`REPLAN_MODES`)
    :param replan_period: the online replanning interval (s), > 0
    :param control_hz: the control rate of the env it runs in (Hz; the currents themselves are by time)
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        trajectory: str | Trajectory | None = "cube",
        margin: float = 5e-3,
        weight: float | None = None,
        force_convention: str = "correct",
        control_hz: float = CONTROL_HZ,
        replan: str = "plan",
        replan_period: float = 0.2,
    ) -> None:
        if replan not in REPLAN_MODES:
            raise ValueError(f"unknown replan mode {replan!r}; choose one of {list(REPLAN_MODES)}")
        if not (np.isfinite(replan_period) and replan_period > 0):
            raise ValueError(f"replan_period must be a finite number of seconds > 0, got {replan_period!r}")
        system = load_system(system)
        super().__init__(system, control_hz)
        self.model = NominalModel.paper(system, force_convention)
        self.replan = replan
        self.replan_period = float(replan_period)
        self.weight = self.model.weight if weight is None else float(weight)
        self.force_convention = force_convention
        self.plan: CurrentPlan | None = None
        traj = plannable_trajectory(system, trajectory)
        self.trajectory = traj
        if replan == "online":
            return
        if traj is None:
            raise ValueError(
                "the open-loop policy plans ahead: give a 'cube', 'hold' or 'excite' trajectory or a Trajectory, "
                "or replan='online' (the CLI's --policy open-loop-online) to follow the observed reference"
            )
        self.plan = plan_open_loop(system, traj, self.model.alpha, self.weight, margin, convention=force_convention)

    def _new_controller(self) -> _OpenLoopController | _OnlineIslandController:
        if self.plan is not None:
            return _OpenLoopController(self.plan)
        force = np.array([0.0, 0.0, self.weight])
        return _OnlineIslandController(
            self.system, self.model.alpha, force, self.force_convention, self.replan_period, 1.0 / self.control_hz
        )
