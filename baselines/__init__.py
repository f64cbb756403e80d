"""The paper's controller: EKF, PID, SQP force allocation, stable islands, open-loop planner, policies.

Note: the top-level name ``baselines`` can clash with unrelated PyPI packages
of the same name (e.g. OpenAI's); install eddy-gym in its own virtual environment.
"""

from baselines.allocation import AllocationResult, ForceAllocator
from baselines.ekf import EKF
from baselines.islands import Island, IslandSearch, stable_islands
from baselines.nominal import NominalModel
from baselines.open_loop_policy import OpenLoopPolicy
from baselines.pid import PID, design_gains
from baselines.pid_sqp_policy import OBSERVERS, STARTS, STRATEGIES, TUNING_NAMES, PidSqpPolicy
from baselines.planner import CurrentPlan, plan_open_loop
from baselines.scale_ekf import ScaleEKF
from baselines.tuning import TUNINGS, LoopTuning

__all__ = [
    "AllocationResult",
    "CurrentPlan",
    "EKF",
    "ForceAllocator",
    "Island",
    "NominalModel",
    "OBSERVERS",
    "OpenLoopPolicy",
    "PID",
    "PidSqpPolicy",
    "STARTS",
    "STRATEGIES",
    "TUNING_NAMES",
    "TUNINGS",
    "LoopTuning",
    "ScaleEKF",
    "design_gains",
    "plan_open_loop",
    "stable_islands",
    "IslandSearch",
]
