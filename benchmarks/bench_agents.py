"""SB3 plumbing and training speed.

1. Env stepping: the batched VecEnv adapter against SB3's DummyVecEnv of single envs
   (random actions in [-0.5, 0.5]; episodes end and auto-reset, as early in training).
2. PPO training steps/s per action level, on the batched level env (32 trials, one compiled
   call per update for the residual level's baseline) and on a DummyVecEnv of 8 wrapped single
   envs; the residual level's wall time against the currents level's for the same steps, with the
   level's defaults (the paper's filter, min-delta) and as the shipped config runs it (the
   force-scale observer, min-power).
3. The baseline controller inside the residual env: batched compiled rows against the per-row
   Python controller (one update of 256 rows).

Run: ``python -m benchmarks.bench_agents`` (needs the ``rl`` or ``test`` extra). One torch thread.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import eddy_gym  # noqa: F401  (registers the envs)
from agents.action_levels import LevelWrapper
from agents.vec_env import EddyVecEnv, LevelVecEnv
from baselines import PidSqpPolicy
from benchmarks.common import machine

ENV = {"trajectory": "random", "trajectory_kwargs": {"duration": 30.0}, "randomize": "wide"}
LEVELS = (
    ("currents", "currents", {}),
    ("force", "force", {}),
    ("residual", "residual", {}),  # the paper's filter, min-delta (the level's defaults)
    ("residual, shipped", "residual", {"observer": "force-scale", "strategy": "min-power", "residual_scale": 3e-5}),
)
"""(name, level, settings): the levels' defaults, and the residual level as its shipped config runs it."""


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


def ppo_rate(venv, steps: int) -> float:
    """Env steps per second of PPO learning (collection and updates), after a warm-up rollout."""
    n_steps = max(4096 // venv.num_envs, 16)
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=512, n_epochs=10, seed=0, device="cpu",
                policy_kwargs={"net_arch": [64, 64], "log_std_init": -2.0})  # fmt: skip
    model.learn(n_steps * venv.num_envs)  # warm-up: compiled kernels, torch
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    dummy = rate(DummyVecEnv([lambda: gym.make("EddySphere-5coil-v0") for _ in range(8)]), 1500)
    print(f"DummyVecEnv(8 x EddySphere-5coil-v0): {dummy:,.0f} env-steps/s")
    for n in (8, 64, 256):
        ours = rate(EddyVecEnv("EddySphere-5coil-v0", num_envs=n), max(200, 12_000 // n))
        print(f"EddyVecEnv x{n}: {ours:,.0f} env-steps/s = {ours / dummy:.1f}x DummyVecEnv(8)")

    print("\nPPO training, env steps/s (random 30 s paths, wide randomization):")
    batched: dict[str, float] = {}
    for name, level, kwargs in LEVELS:
        venv = LevelVecEnv(EddyVecEnv("EddySphere-5coil-v0", num_envs=32, **ENV), level, **kwargs)
        batched[name] = ppo_rate(venv, 40_960)
        single = DummyVecEnv(
            [lambda: LevelWrapper(gym.make("EddySphere-5coil-v0", **ENV), level, **kwargs) for _ in range(8)]
        )
        per_env = ppo_rate(single, 16_384)
        print(f"  {name:17s} batched x32: {batched[name]:,.0f}   DummyVecEnv x8 of wrappers: {per_env:,.0f}"
              f"   ({batched[name] / per_env:.1f}x)")  # fmt: skip
    for name in ("residual", "residual, shipped"):
        print(f"  {name} wall time / currents wall time, same steps: {batched['currents'] / batched[name]:.2f}"
              " (aim: < 2)")  # fmt: skip

    vec = gym.make_vec("EddySphere-5coil-v0", num_envs=256, vectorization_mode="vector_entry_point", trajectory="hold")
    obs, _ = vec.reset(seed=0)
    for compiled in (True, False):
        policy = PidSqpPolicy("5coil", trajectory="hold", compiled=compiled)
        policy.predict(obs, episode_start=np.ones(256, bool))
        t0 = time.perf_counter()
        reps = 20 if compiled else 3
        for _ in range(reps):
            policy.predict(obs)
        ms = (time.perf_counter() - t0) / reps * 1e3
        print(f"baseline, one update of 256 rows, {'compiled batched' if compiled else 'per-row Python'}: {ms:.1f} ms")


if __name__ == "__main__":
    main()
