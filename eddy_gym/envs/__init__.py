"""Gymnasium environments: the single env, the batched vector env, rendering, registration.

The env classes load on first use (they pull in the compiled kernels), so
importing this package, or ``eddy_gym``, only registers the ids.
"""

from __future__ import annotations

import importlib
from typing import Any

from eddy_gym.envs.registration import ENV_IDS, register_envs

__all__ = ["ENV_IDS", "EddySimulation", "EddySphereEnv", "EddySphereVectorEnv", "RewardWeights", "register_envs"]

_LAZY = {
    "EddySphereEnv": "eddy_gym.envs.eddy_sphere",
    "EddySphereVectorEnv": "eddy_gym.envs.vector",
    "EddySimulation": "eddy_gym.envs.simulation",
    "RewardWeights": "eddy_gym.envs.simulation",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
