"""SB3 plumbing: the batched VecEnv adapter against SB3's DummyVecEnv of single envs, same run.

Random actions in [-0.5, 0.5] (episodes end and auto-reset, as early in training).
Run: ``python -m benchmarks.bench_agents`` (needs the ``rl`` or ``test`` extra).
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

import eddy_gym  # noqa: F401  (registers the envs)
from agents.vec_env import EddyVecEnv
from benchmarks.common import machine


def rate(venv, steps: int) -> float:
    rng = np.random.default_rng(0)
    venv.seed(0)
    venv.reset()
    actions = rng.uniform(-0.5, 0.5, (steps + 50, venv.num_envs, 5)).astype(np.float32)
    for k in range(50):
        venv.step(actions[k])
    t0 = time.perf_counter()
    for k in range(50, steps + 50):
        venv.step(actions[k])
    return steps * venv.num_envs / (time.perf_counter() - t0)


def main() -> None:
    print(f"machine: {machine()}")
    dummy = rate(DummyVecEnv([lambda: gym.make("EddySphere-5coil-v0") for _ in range(8)]), 1500)
    print(f"DummyVecEnv(8 x EddySphere-5coil-v0): {dummy:,.0f} env-steps/s")
    for n in (8, 64, 256):
        ours = rate(EddyVecEnv("EddySphere-5coil-v0", num_envs=n), max(200, 12_000 // n))
        print(f"EddyVecEnv x{n}: {ours:,.0f} env-steps/s = {ours / dummy:.1f}x DummyVecEnv(8)")


if __name__ == "__main__":
    main()
