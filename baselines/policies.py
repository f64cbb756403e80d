"""The paper's controllers as policies with Stable-Baselines3's ``predict()`` signature.

Both read only the observation (decoded with the shared
:class:`eddy_gym.observation.ObservationLayout`), so they run unchanged in the
env and on the rig; both follow :class:`eddy_gym.policy.Policy`
(:class:`~baselines.batched_policy.BatchedPolicy`).  This module gathers them
under one name:

* :class:`PidSqpPolicy` (:mod:`baselines.pid_sqp_policy`): EKF -> PID -> SQP force
  allocation, with the paper's three current-reference strategies
  ``min-delta``, ``min-power``, ``reference``; one row on its own is a
  :class:`PidSqpController` (:mod:`baselines.pid_sqp_controller`).
* :class:`OpenLoopPolicy` (:mod:`baselines.open_loop_policy`): plays the stable
  open-loop current plan, or finds islands online along the observed reference; ignores
  measurements.
"""

from baselines.batched_policy import BatchedPolicy
from baselines.open_loop_policy import OpenLoopPolicy
from baselines.pid_sqp_controller import PidSqpController
from baselines.pid_sqp_policy import MAX_REJECTIONS, OBSERVERS, STARTS, STRATEGIES, TUNING_NAMES, PidSqpPolicy

__all__ = [
    "PidSqpPolicy",
    "PidSqpController",
    "OpenLoopPolicy",
    "STRATEGIES",
    "OBSERVERS",
    "STARTS",
    "TUNING_NAMES",
    "MAX_REJECTIONS",
    "BatchedPolicy",
]
