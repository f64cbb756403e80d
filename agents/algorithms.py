"""The training algorithms by name: Stable-Baselines3 and sb3-contrib classes, imported on demand."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

__all__ = ["ALGORITHMS", "algorithm_class", "default_policy", "steps_per_iteration", "whole_iterations"]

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


ON_POLICY = ("ppo", "recurrent-ppo")
_DEFAULT_N_STEPS = {"ppo": 2048, "recurrent-ppo": 128}
"""SB3's and sb3-contrib's own ``n_steps`` where a config gives none."""


def steps_per_iteration(algo: str, n_envs: int, hyperparams: Mapping[str, Any]) -> tuple[int | None, str]:
    """The env steps one training iteration takes (SB3 stops only between iterations), and their name.

    On-policy (PPO): a rollout of ``n_steps`` per env; off-policy: ``train_freq`` steps per env (1
    unless given). A run of T steps therefore runs T rounded up to a multiple of this. None where
    ``train_freq`` counts episodes: the run then ends at the first episode end after T.
    """
    if algo in ON_POLICY:
        n_steps = int(hyperparams.get("n_steps", _DEFAULT_N_STEPS[algo]))
        return n_steps * n_envs, f"rollouts of {n_steps} x {n_envs} envs"
    freq = hyperparams.get("train_freq", 1)
    if isinstance(freq, (list, tuple)):
        if len(freq) == 2 and str(freq[1]).startswith("episode"):
            return None, f"training every {freq[0]} episode(s) of {n_envs} envs"
        freq = freq[0]
    every = max(int(freq), 1)
    return every * n_envs, f"steps of {n_envs} envs" if every == 1 else f"{every} steps of {n_envs} envs"


def whole_iterations(timesteps: int, per_iteration: int | None) -> int:
    """The env steps a run asked for ``timesteps`` runs: the first whole multiple of ``per_iteration`` at
    or above (``timesteps`` itself where the iterations are whole episodes: at least that many)."""
    if per_iteration is None:
        return int(timesteps)
    return -(-int(timesteps) // int(per_iteration)) * int(per_iteration)
