"""The metadata a trained model carries (``model.json``): what it is, and how it was trained."""

from __future__ import annotations

import shlex
from typing import Any

from agents.action_levels import ActionLevel
from agents.config import TrainConfig
from agents.trained_policy import METADATA_FORMAT, ObservationNormalizer
from agents.training_env import ENV_SYSTEMS
from eddy_gym.policy import EnvSpec

__all__ = ["model_metadata", "training_record"]


def model_metadata(cfg: TrainConfig, spec: EnvSpec, level: ActionLevel, normalizer: ObservationNormalizer) -> dict:
    """The metadata of a model trained with ``cfg`` (see :data:`agents.trained_policy.METADATA_KEYS`)."""
    return {
        "system": ENV_SYSTEMS[cfg.env_id],
        "format": METADATA_FORMAT,
        "algorithm": cfg.algo,
        "action_level": cfg.level,
        "level_kwargs": level.kwargs,
        "observation": cfg.options.to_dict(),
        "env_spec": spec.to_dict(),
        "normalization": normalizer.to_dict(),
        "env_id": cfg.env_id,
        "policy": cfg.policy,
    }


def training_record(
    recorded: dict[str, Any], steps: int, wall_s: float, trial_seeds: list[int], imitation: dict[str, Any] | None
) -> dict[str, Any]:
    """The ``training`` block of a model's metadata.

    :param recorded: the run's recorded configuration (``config.yml``: command, seed, config)
    :param steps: env steps trained
    :param wall_s: wall time of the training (s), the imitation warm start included
    :param trial_seeds: the first and last trial seed of the training env's last seeded reset
    :param imitation: the imitation warm start's record (None: none; ``warm_start`` then reads
        ``"none"``: trained from scratch)
    """
    return {
        "command": shlex.join(recorded["command"]),
        "seed": recorded["seed"],
        "steps": int(steps),
        "wall_s": round(wall_s, 1),
        "n_envs": recorded["n_envs"],
        "trial_seeds": trial_seeds,
        "warm_start": "none" if imitation is None else "imitation",
        "imitation": imitation,
        "config": recorded,
    }
