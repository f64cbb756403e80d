"""The training env of ``eddy-gym train``: batched env -> action level -> monitor -> normalisation."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from agents.config import TrainConfig
from agents.seeds import train_seed
from agents.trained_policy import ObservationNormalizer
from eddy_gym.envs.registration import ENV_IDS as REGISTERED_IDS

__all__ = ["ENV_SYSTEMS", "ENV_IDS", "build_env", "find_level_env", "normalizer_of", "trial_seeds"]

ENV_SYSTEMS = REGISTERED_IDS
"""Env id -> the bundled system it runs."""
ENV_IDS = tuple(ENV_SYSTEMS)


def build_env(cfg: TrainConfig, seed: int, n_envs: int | None = None) -> Any:
    """The training env: batched env -> action level -> monitor -> normalisation (if configured).

    A level with the ``privileged`` option gets an env made with ``privileged=True``."""
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

    from agents.vec_env import EddyVecEnv, LevelVecEnv

    env_kwargs = {**cfg.env_kwargs, **({"privileged": True} if cfg.options.privileged else {})}
    try:
        venv = EddyVecEnv(cfg.env_id, num_envs=n_envs or cfg.n_envs, **env_kwargs)
    except TypeError as exc:
        raise ValueError(f"env_kwargs {sorted(cfg.env_kwargs)}: {exc}") from None
    venv.seed(train_seed(seed))
    level = LevelVecEnv(venv, cfg.level, **cfg.options.to_dict(), **cfg.level_kwargs)
    env: VecEnv = VecMonitor(level)
    if cfg.normalize is not None:
        kwargs = {"gamma": cfg.hyperparams.get("gamma", 0.99), **cfg.normalize}
        try:
            env = VecNormalize(env, **kwargs)
        except TypeError as exc:
            raise ValueError(f"normalize {cfg.normalize}: {exc}") from None
    return env


def find_level_env(env: Any) -> Any:
    """The :class:`~agents.vec_env.LevelVecEnv` inside the training env's wrappers."""
    from agents.vec_env import LevelVecEnv

    obj = env
    while not isinstance(obj, LevelVecEnv):
        obj = obj.venv
    return obj


def normalizer_of(env: Any) -> ObservationNormalizer:
    """The training env's observation normalisation (its statistics so far), as models carry it."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(env, VecNormalize) and env.norm_obs:
        rms = cast(RunningMeanStd, env.obs_rms)  # a dict only for Dict observation spaces; the levels' are Box
        return ObservationNormalizer(
            np.asarray(rms.mean, float).copy(), np.asarray(rms.var, float).copy(),
            float(env.clip_obs), float(env.epsilon),
        )  # fmt: skip
    return ObservationNormalizer()


def trial_seeds(env: Any) -> list[int]:
    """The first and last trial seed of the training env's last seeded reset."""
    seeds = find_level_env(env).venv.reset_seeds
    return [int(seeds[0]), int(seeds[-1])] if seeds else []
