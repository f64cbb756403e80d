"""The envs in RLlib: ``register()`` adds them to Ray's env registry (needs the ``[rllib]`` extra).

After ``register()``, an RLlib config names an env by its id and passes the env's keyword arguments
as its ``env_config``::

    from ray.rllib.algorithms.ppo import PPOConfig
    import eddy_gym.rllib

    eddy_gym.rllib.register()
    config = (
        PPOConfig()
        .environment("EddySphere-5coil-v0", env_config={"trajectory": "random", "randomize": "default"})
        .env_runners(num_envs_per_env_runner=64, gym_env_vectorize_mode="vector_entry_point")
    )

With ``gym_env_vectorize_mode="vector_entry_point"`` each env runner builds one batched
:class:`~eddy_gym.envs.EddySphereVectorEnv` of ``num_envs_per_env_runner`` trials (one compiled
simulation; the fast path); with RLlib's default (``"sync"``) it steps that many single envs one
after the other. RLlib's own keys in ``env_config`` (``worker_index``, ``num_envs`` ...) are not
passed to the env. Importing this module does not import Ray; ``register()`` does.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any

import gymnasium as gym

from eddy_gym.envs.registration import ENV_IDS, register_envs

__all__ = ["register", "make_env"]


def make_env(env_id: str, env_config: Mapping[str, Any] | None = None) -> Any:
    """The env ``env_id`` with ``env_config`` as its arguments; batched when RLlib asks for ``num_envs``.

    RLlib passes an ``EnvContext``: a dict of the user's ``env_config`` that also carries the
    runner's ``worker_index``, ``vector_index`` and ``num_workers`` as attributes, and ``num_envs``
    as a key when it vectorises through the env's own vector entry point.
    """
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; choose one of {list(ENV_IDS)}")
    kwargs = dict(env_config or {})
    num_envs = kwargs.pop("num_envs", None)
    register_envs()
    if num_envs is None:
        return gym.make(env_id, **kwargs)
    return gym.make_vec(env_id, num_envs=int(num_envs), vectorization_mode="vector_entry_point", **kwargs)


def register() -> tuple[str, ...]:
    """Register both env ids with Ray's env registry (idempotent); returns the ids."""
    from ray.tune.registry import register_env

    for env_id in ENV_IDS:
        register_env(env_id, partial(make_env, env_id))
    return tuple(ENV_IDS)
