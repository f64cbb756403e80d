"""Environment throughput against Gymnasium's Pendulum-v1, measured in the same run.

* single env through ``gymnasium.make`` (all default wrappers) vs ``Pendulum-v1``
  through ``gymnasium.make``: target >= 0.2x Pendulum's steps/s;
* the batched vector env at 256 trials vs a ``SyncVectorEnv`` of 8 Pendulums
  (env-steps/s): target >= 3x.

The eddy envs hold the sphere open-loop on a stable current so no episode ends
early.  Run: ``python -m benchmarks.bench_env``.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import eddy_gym  # noqa: F401  (registers the envs)
from benchmarks.common import machine

HOLD = np.array([0.228, -0.999, -1.0, -0.999, 0.342], dtype=np.float32)  # a stable island at the centre


def steps_per_second(step, reset, n: int) -> float:
    for _ in range(200):  # warm-up (and numba compilation on a cold cache)
        if step():
            reset()
    t0 = time.perf_counter()
    for _ in range(n):
        if step():
            reset()
    return n / (time.perf_counter() - t0)


def single(env_id: str, action: np.ndarray, options: dict | None = None, n: int = 20000) -> float:
    env = gym.make(env_id)
    env.reset(seed=0, options=options)

    def step() -> bool:
        _, _, te, tr, _ = env.step(action)
        return te or tr

    return steps_per_second(step, lambda: env.reset(options=options), n)


def vector(env: gym.vector.VectorEnv, action: np.ndarray, options: dict | None = None, n: int = 1000) -> float:
    env.reset(seed=0, options=options)
    return steps_per_second(lambda: bool(env.step(action)[2].any() and False), lambda: None, n) * env.num_envs


def main() -> None:
    print(f"machine: {machine()}")
    opts = {"currents": HOLD * 100.0}
    pend = single("Pendulum-v1", np.array([0.5], np.float32))
    eddy = single("EddySphere-5coil-v0", HOLD, opts)
    print(
        f"single env via gymnasium.make: Pendulum-v1 {pend:,.0f} steps/s, EddySphere-5coil-v0 {eddy:,.0f} steps/s "
        f"({1e6 / eddy:.1f} us/step): ratio {eddy / pend:.2f}x (target >= 0.2x)"
    )
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1") for _ in range(8)])
    p8 = vector(sync, np.full((8, 1), 0.5, np.float32), n=3000)
    for n_envs in (8, 64, 256, 1024):
        vec = gym.make_vec("EddySphere-5coil-v0", num_envs=n_envs, vectorization_mode="vector_entry_point")
        rate = vector(vec, np.tile(HOLD, (n_envs, 1)), opts, n=max(100, 200_000 // n_envs))
        mark = " (target >= 3x)" if n_envs == 256 else ""
        print(
            f"batched EddySphere-5coil-v0 x{n_envs}: {rate:,.0f} env-steps/s = {rate / p8:.2f}x SyncVectorEnv(8 x Pendulum-v1) "
            f"at {p8:,.0f} env-steps/s{mark}"
        )


if __name__ == "__main__":
    main()
