"""The reward's scale for your own training script: the paper's controller's return on your episodes.

An episode return means little alone (the env's reward costs the tracking error in mm per update,
capped at 10, plus a loss cost: docs/env.md). :func:`baseline_returns` gives the return the paper's
controller (``pid-sqp min-delta``) earns on exactly the episodes an :class:`~agents.vec_env.EddyVecEnv`
of ``episodes`` trials seeded with ``seed`` runs first, in trial order; an agent evaluated on the
same env (SB3's ``evaluate_policy`` with one episode per trial) runs the same episodes, so the two
means compare like with like (``evaluate_policy`` lists its returns in the order the episodes end,
not by trial).

Compare with care: the return is undiscounted, and a loss costs a bounded amount. On a long
episode a controller that tracks at 0.7 mm (about -0.7 per update) can score below one that
drops the sample in its first seconds (about -1,100 plus the cost up to the loss). RMSE and lost
trials (``eddy-gym evaluate``) rank controllers; the return says what scale a learner sees.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["baseline_returns"]


def baseline_returns(
    env_id: str = "EddySphere-5coil-v0", episodes: int = 8, seed: int = 0, **env_kwargs: Any
) -> NDArray[np.float64]:
    """The paper's controller's return on each of the first episodes of ``EddyVecEnv(env_id, episodes, **env_kwargs)``
    seeded with ``seed`` (trial ``k`` seeded ``seed + k``, as SB3's ``VecEnv.seed`` seeds them).

    :param env_id: a registered eddy-gym id
    :param episodes: number of episodes (one per trial)
    :param seed: the first trial's seed
    :param env_kwargs: the env's arguments (``trajectory``, ``randomize``, ``reward``, ...);
        ``privileged`` is dropped (it changes the observation, never the episode or its reward)
    :returns: the returns (episodes,), in trial order
    """
    from agents.vec_env import EddyVecEnv
    from baselines import PidSqpPolicy

    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    env_kwargs = {k: v for k, v in env_kwargs.items() if k != "privileged"}
    venv = EddyVecEnv(env_id, num_envs=int(episodes), **env_kwargs)
    try:
        venv.seed(int(seed))
        obs: NDArray[np.float32] = venv.reset()
        policy = PidSqpPolicy(venv.system, trajectory=env_kwargs.get("trajectory", "cube"))
        returns = np.zeros(int(episodes))
        running = np.ones(int(episodes), dtype=bool)
        start = np.ones(int(episodes), dtype=bool)
        while running.any():
            action, _ = policy.predict(obs, episode_start=start, deterministic=True)
            venv.step_async(action)
            obs, reward, done, _ = venv.step_wait()  # EddyVecEnv's own (typed) step
            returns[running] += reward[running]
            running &= ~done
            start = done  # finished trials restart (and are no longer counted)
        return returns
    finally:
        venv.close()
