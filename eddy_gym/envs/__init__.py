"""Gymnasium environments: the single env, the batched vector env, rendering, registration."""

from eddy_gym.envs.eddy_sphere import EddySphereEnv
from eddy_gym.envs.registration import ENV_IDS, register_envs
from eddy_gym.envs.simulation import EddySimulation, RewardWeights
from eddy_gym.envs.vector import EddySphereVectorEnv

__all__ = ["ENV_IDS", "EddySimulation", "EddySphereEnv", "EddySphereVectorEnv", "RewardWeights", "register_envs"]
