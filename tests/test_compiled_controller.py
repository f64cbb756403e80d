"""The compiled batched PID + SQP controller is the per-row controller: same actions, estimates, rejections."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from baselines import PidSqpPolicy
from eddy_gym.sensors import CameraNoise


@pytest.mark.parametrize("strategy", ["min-delta", "min-power", "reference"])
def test_compiled_and_per_row_controllers_act_alike(strategy: str) -> None:
    n = 3
    vec = gym.make_vec(
        "EddySphere-5coil-v0", num_envs=n, vectorization_mode="vector_entry_point", trajectory="hold",
        trajectory_kwargs={"duration": 14.0}, randomize=True, camera_noise=CameraNoise(outlier=0.03, dropout=0.05),
    )  # fmt: skip
    fast = PidSqpPolicy("5coil", strategy, trajectory="hold")
    slow = PidSqpPolicy("5coil", strategy, trajectory="hold", compiled=False)
    assert fast.compiled and not slow.compiled
    obs, _ = vec.reset(seed=20)
    start = np.ones(n, bool)
    for k in range(300):
        if k == 150:
            fast.reset(np.array([False, True, False]))  # a restart mid-run, one row only
            slow.reset(np.array([False, True, False]))
        a, _ = fast.predict(obs, episode_start=start)
        b, _ = slow.predict(obs, episode_start=start)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"update {k}")
        np.testing.assert_allclose(fast.position_estimate(), slow.position_estimate(), rtol=0, atol=1e-15)
        start[:] = False
        obs, _, terminated, truncated, _ = vec.step(a)
        assert not terminated.any()
    np.testing.assert_array_equal(fast.rejected_measurements(), slow.rejected_measurements())
    assert fast.rejected_measurements().sum() > 0  # the outlier gate was exercised


def test_the_compiled_controller_handles_a_single_observation() -> None:
    env = gym.make("EddySphere-5coil-v0")
    obs, _ = env.reset(seed=0)
    fast, slow = PidSqpPolicy("5coil"), PidSqpPolicy("5coil", compiled=False)
    for k in range(20):
        a, _ = fast.predict(obs, episode_start=k == 0)
        b, _ = slow.predict(obs, episode_start=k == 0)
        assert a.shape == (5,) and a.dtype == np.float32
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)
