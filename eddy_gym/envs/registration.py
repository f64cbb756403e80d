"""Registers ``EddySphere-5coil-v0`` and ``EddySphere-4coil-v0`` with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from eddy_gym.trajectories import CUBE_DURATION

__all__ = ["ENV_IDS", "register_envs"]

CONTROL_HZ = 30
ENV_IDS = {"EddySphere-5coil-v0": "5coil", "EddySphere-4coil-v0": "4coil"}


def register_envs() -> None:
    """Register both environments (idempotent)."""
    for env_id, system in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="eddy_gym.envs.eddy_sphere:EddySphereEnv",
            vector_entry_point="eddy_gym.envs.vector:EddySphereVectorEnv",
            max_episode_steps=int(round(CUBE_DURATION * CONTROL_HZ)),
            kwargs={"system": system, "trajectory": "cube", "randomize": False, "control_hz": CONTROL_HZ},
        )
