"""Registers ``EddySphere-5coil-v0`` and ``EddySphere-4coil-v0`` with Gymnasium.

No ``max_episode_steps`` is registered: the environment truncates itself at the
end of its trajectory (duration x control rate updates, e.g. 3270 for the cube
at 30 Hz and 6540 at 60 Hz), so the episode follows the rate and the
trajectory for ``gymnasium.make`` and ``gymnasium.make_vec`` alike.  Passing
``max_episode_steps=N`` still truncates earlier.
"""

from __future__ import annotations

import gymnasium as gym

from eddy_gym.sensing import FRAME_RATE_HZ

__all__ = ["CONTROL_HZ", "ENV_IDS", "register_envs"]

CONTROL_HZ = FRAME_RATE_HZ
"""The default control rate (Hz): one update per camera frame (30 Hz, assumed: the paper states
no camera or control rate)."""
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
            kwargs={"system": system, "trajectory": "cube", "randomize": False, "control_hz": CONTROL_HZ},
        )
