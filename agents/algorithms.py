"""The training algorithms by name: Stable-Baselines3 and sb3-contrib classes, imported on demand."""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["ALGORITHMS", "algorithm_class", "default_policy"]

ALGORITHMS: dict[str, tuple[str, str]] = {
    "ppo": ("stable_baselines3", "PPO"),
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "tqc": ("sb3_contrib", "TQC"),
    "recurrent-ppo": ("sb3_contrib", "RecurrentPPO"),
}
"""Our name -> (module, class). ``recurrent-ppo`` is rl-baselines3-zoo's ``ppo_lstm``."""


def algorithm_class(name: str) -> Any:
    """The algorithm class for a name; ``ValueError`` for an unknown one or a missing package."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {list(ALGORITHMS)}")
    module, cls = ALGORITHMS[name]
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError:
        package = module.replace("_", "-")
        raise ValueError(f"algorithm {name!r} needs the {package!r} package: pip install 'eddy-gym[rl]'") from None


def default_policy(name: str) -> str:
    """The default network of an algorithm: an MLP, with an LSTM for ``recurrent-ppo``."""
    return "MlpLstmPolicy" if name == "recurrent-ppo" else "MlpPolicy"
