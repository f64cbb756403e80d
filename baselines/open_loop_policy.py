"""The stable-island open-loop controller as a policy: plays the current plan by time, ignores measurements."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from baselines.batched_policy import BatchedPolicy
from baselines.nominal import NominalModel
from baselines.planner import CurrentPlan, plan_open_loop, plannable_trajectory
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.tasks.trajectories import Trajectory

__all__ = ["OpenLoopPolicy"]


class _OpenLoopController:
    """One row of :class:`OpenLoopPolicy`: the plan's currents at the observation's time."""

    def __init__(self, plan: CurrentPlan) -> None:
        self.plan = plan

    def reset(self, d: dict[str, NDArray[np.float64]]) -> None:
        """Nothing to restart: the plan is by time."""

    def act(self, d: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """The planned currents (A) at the time (s) of one decoded observation ``d``."""
        return self.plan.at(float(d["time"]))


class OpenLoopPolicy(BatchedPolicy):
    """The stable-island open-loop controller: plays the plan by time, ignores measurements.

    :param system: coil system; :param trajectory: name or Trajectory (planned at construction)
    :param margin: stability margin of the plan (N/m); :param weight: weight it assumes (N)
    :param control_hz: the control rate of the env it runs in (Hz; the plan itself is by time)
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        trajectory: str | Trajectory = "cube",
        margin: float = 5e-3,
        weight: float | None = None,
        force_convention: str = "correct",
        control_hz: float = CONTROL_HZ,
    ) -> None:
        system = load_system(system)
        super().__init__(system, control_hz)
        traj = plannable_trajectory(system, trajectory)
        if traj is None:
            raise ValueError("the open-loop policy plans ahead: give a 'cube' or 'hold' trajectory or a Trajectory")
        self.model = NominalModel.paper(system, force_convention)
        self.trajectory = traj
        self.plan = plan_open_loop(
            system,
            traj,
            self.model.alpha,
            self.model.weight if weight is None else weight,
            margin,
            convention=force_convention,
        )

    def _new_controller(self) -> _OpenLoopController:
        return _OpenLoopController(self.plan)
