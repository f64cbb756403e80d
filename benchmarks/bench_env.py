"""Environment throughput against Gymnasium's Pendulum-v1, measured in the same run.

* single env through ``gymnasium.make`` (all default wrappers) vs ``Pendulum-v1``
  through ``gymnasium.make``, holding still and under uniform random actions with a reset
  whenever an episode ends: target >= 0.4x Pendulum's steps/s (random actions, resets);
* the batched vector env at 256 trials vs a ``SyncVectorEnv`` of 8 Pendulums
  (env-steps/s): held still on an open-loop hold, where nothing ends (target >= 3x), and driven
  by small random actions, where most episodes end within seconds and the autoresets are part of
  the cost, as in RL training (target >= 8x; alternated with Pendulum over five rounds, the median);
* the batched env at 256 trials on the rig plant against the nominal plant;
* a masked batched reset of k of 256 trials, in units of one batched step
  (target: a few steps).

Run: ``python -m benchmarks.bench_env``.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numba
import numpy as np

import eddy_gym  # noqa: F401  (registers the envs)
from benchmarks.common import machine
from eddy_gym.calibration import load_system
from eddy_gym.envs.simulation import PARALLEL_MIN_TRIALS

HOLD = np.array([0.228, -0.999, -1.0, -0.999, 0.342], dtype=np.float32)  # a stable island at the centre
HOLD_LIMIT = load_system("5coil").current_limit  # A: HOLD is in units of it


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


def single_random(env_id: str, n: int = 20000, seed: int = 0) -> tuple[float, int]:
    """Steps/s of one env under uniform random actions (its action space's), resetting whenever an
    episode ends (the resets are part of the cost), and how many resets that took."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1000)]
    resets = 0

    def step() -> bool:
        nonlocal resets
        _, _, te, tr, _ = env.step(actions[step.k % 1000])  # type: ignore[attr-defined]
        step.k += 1  # type: ignore[attr-defined]
        return te or tr

    def reset() -> None:
        nonlocal resets
        resets += 1
        env.reset()

    step.k = 0  # type: ignore[attr-defined]
    rate = steps_per_second(step, reset, n)
    return rate, resets


def vector(env: gym.vector.VectorEnv, action: np.ndarray, options: dict | None = None, n: int = 1000) -> float:
    env.reset(seed=0, options=options)
    return steps_per_second(lambda: bool(env.step(action)[2].any() and False), lambda: None, n) * env.num_envs


def main() -> None:
    print(f"machine: {machine()}")
    opts = {"currents": HOLD * HOLD_LIMIT}
    pend = single("Pendulum-v1", np.array([0.5], np.float32))
    eddy = single("EddySphere-5coil-v0", HOLD, opts)
    print(
        f"single env via gymnasium.make: Pendulum-v1 {pend:,.0f} steps/s, EddySphere-5coil-v0 {eddy:,.0f} steps/s "
        f"({1e6 / eddy:.1f} us/step): ratio {eddy / pend:.2f}x, holding still"
    )
    pend_r, pend_resets = single_random("Pendulum-v1")
    eddy_r, eddy_resets = single_random("EddySphere-5coil-v0")
    print(
        f"single env under random actions, resetting at episode ends: Pendulum-v1 {pend_r:,.0f} steps/s "
        f"({pend_resets} resets), EddySphere-5coil-v0 {eddy_r:,.0f} steps/s ({1e6 / eddy_r:.1f} us/step, "
        f"{eddy_resets} resets): ratio {eddy_r / pend_r:.2f}x (target >= 0.4x)"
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
    nominal = vector(_vec(256), np.tile(HOLD, (256, 1)), opts, n=800)
    rig = vector(_vec(256, plant="rig"), np.tile(HOLD, (256, 1)), opts, n=800)
    print(
        f"batched x256, hold, rig plant: {rig:,.0f} env-steps/s = {rig / nominal:.2f}x the nominal plant's "
        f"{nominal:,.0f} (its camera bias, outlier bursts and bath flow per update)"
    )
    main_resets(sync, p8)


def _vec(n_envs: int, **kwargs: object) -> gym.vector.VectorEnv:
    return gym.make_vec("EddySphere-5coil-v0", num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)


def random_actions(n_envs: int, steps: int = 600, seed: int = 0) -> tuple[float, float]:
    """Env-steps/s of the batched env under uniform random actions in [-0.5, 0.5] (autoresets on),
    and the fraction of env-steps that were resets."""
    vec = gym.make_vec("EddySphere-5coil-v0", num_envs=n_envs, vectorization_mode="vector_entry_point")
    vec.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-0.5, 0.5, (steps + 100, n_envs, 5)).astype(np.float32)
    ends = 0
    for k in range(100):  # warm-up: the first episodes all start together
        vec.step(actions[k])
    t0 = time.perf_counter()
    for k in range(100, steps + 100):
        _, _, te, tr, _ = vec.step(actions[k])
        ends += int(np.count_nonzero(te | tr))
    rate = steps * n_envs / (time.perf_counter() - t0)
    return rate, ends / (steps * n_envs)


def reset_cost(n_envs: int = 256, rows: int = 8, repeats: int = 200) -> tuple[float, float]:
    """Seconds of a masked reset of ``rows`` trials and of one batched step, 256 trials."""
    vec = gym.make_vec("EddySphere-5coil-v0", num_envs=n_envs, vectorization_mode="vector_entry_point")
    vec.reset(seed=0, options={"currents": HOLD * HOLD_LIMIT})
    sim = vec.unwrapped.sim
    rngs = [np.random.default_rng(k) for k in range(n_envs)]
    mask = np.zeros(n_envs, dtype=bool)
    mask[:rows] = True
    actions = np.tile(HOLD, (n_envs, 1)).astype(float)
    sim.reset(mask, rngs)
    sim.step(actions, rngs)
    t0 = time.perf_counter()
    for _ in range(repeats):
        sim.reset(mask, rngs)
    t_reset = (time.perf_counter() - t0) / repeats
    t0 = time.perf_counter()
    for _ in range(repeats):
        sim.step(actions, rngs)
    t_step = (time.perf_counter() - t0) / repeats
    return t_reset, t_step


def main_resets(sync: gym.vector.VectorEnv, p8: float, rounds: int = 5) -> None:
    """The batched env under random actions against ``sync``, the SyncVectorEnv(8 x Pendulum-v1) that
    read ``p8`` env-steps/s, alternated ``rounds`` times (this VM's speed drifts within a minute):
    each round's ratio and the median."""
    ratios = []
    for k in range(rounds):
        pend = p8 if k == 0 else vector(sync, np.full((8, 1), 0.5, np.float32), n=3000)
        rate, frac = random_actions(256)
        ratios.append(rate / pend)
        print(
            f"batched EddySphere-5coil-v0 x256 under random actions, round {k + 1}: {rate:,.0f} env-steps/s "
            f"({256e6 / rate:.0f} us per batched step) = {rate / pend:.2f}x SyncVectorEnv(8 x Pendulum-v1) at "
            f"{pend:,.0f}; {100 * frac:.2f}% of env-steps end an episode"
        )
    print(
        f"batched x256 under random actions: median {np.median(ratios):.2f}x SyncVectorEnv(8 x Pendulum-v1) "
        f"over {rounds} rounds (range {min(ratios):.2f}-{max(ratios):.2f}x; target >= 8x); "
        f"numba threads: {numba.get_num_threads()} (the batch runs on them from "
        f"{PARALLEL_MIN_TRIALS} trials on)"
    )
    for rows in (1, 8, 64):
        t_reset, t_step = reset_cost(rows=rows)
        print(
            f"masked reset of {rows:3d} of 256 trials: {t_reset * 1e6:,.0f} us = {t_reset / t_step:.2f} batched steps "
            f"({t_step * 1e6:,.0f} us/step); {t_reset / rows * 1e6:.1f} us per trial"
        )


if __name__ == "__main__":
    main()
