"""The SB3 VecEnv adapter over the batched env behaves as SB3's DummyVecEnv of single envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from agents.vec_env import EddyVecEnv  # noqa: E402


def test_the_adapter_equals_dummy_vec_env_through_terminations() -> None:
    n, steps = 3, 150
    kwargs = {"trajectory": "hold", "trajectory_kwargs": {"duration": 11.0}}
    ours = EddyVecEnv("EddySphere-5coil-v0", num_envs=n, info_keys=("position", "lost"), **kwargs)
    theirs = DummyVecEnv([lambda: gym.make("EddySphere-5coil-v0", **kwargs) for _ in range(n)])
    ours.seed(5)
    theirs.seed(5)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for k in range(steps):
        actions = rng.uniform(-0.6, 0.6, (n, 5)).astype(np.float32)
        o1, r1, d1, i1 = ours.step(actions)
        o2, r2, d2, i2 = theirs.step(actions)
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {k}")
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for a, b in zip(i1, i2):
            np.testing.assert_array_equal(a["position"], b["position"])
            assert a["lost"] == b["lost"]
            if "terminal_observation" in b:
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
                assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
                ends += 1
            else:
                assert "terminal_observation" not in a
    assert ends >= 2  # random actions lose samples: the auto-reset path was exercised
    assert r1.dtype == np.float32 and d1.dtype == bool


def test_truncation_is_flagged_for_time_limit_bootstrapping() -> None:
    env = EddyVecEnv(
        "EddySphere-5coil-v0",
        num_envs=2,
        system=_tank(),
        trajectory="hold",
        trajectory_kwargs={"point": [0, 0, 0.5], "duration": 11.0},
    )
    env.reset()
    for _ in range(330):
        _, _, done, infos = env.step(np.zeros((2, 5), np.float32))
    assert done.all() and all(i["TimeLimit.truncated"] for i in infos)


def test_unknown_info_keys_are_refused_and_attributes_are_shared() -> None:
    with pytest.raises(ValueError, match=r"unknown info keys \['speed'\]"):
        EddyVecEnv(num_envs=2, info_keys=("speed",))
    env = EddyVecEnv(num_envs=2)
    assert env.get_attr("control_hz") == [30.0, 30.0] and env.env_is_wrapped(gym.Wrapper) == [False, False]
    with pytest.raises(AttributeError, match="share one simulation"):
        env.set_attr("control_hz", 60.0)


def _tank():
    import eddy_gym

    return eddy_gym.CoilSystem(
        "tank", eddy_gym.load_system("5coil").coils, workspace=np.array([[-1.0, 1], [-1, 1], [-1, 1]])
    )


def test_sb3_ppo_trains_on_the_adapter_in_a_fresh_process() -> None:
    from .helpers import python_output

    code = (
        "from stable_baselines3 import PPO; from agents.vec_env import EddyVecEnv; "
        "venv = EddyVecEnv('EddySphere-5coil-v0', num_envs=4, trajectory='random', randomize=True); "
        "model = PPO('MlpPolicy', venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device='cpu'); "
        "model.learn(256); print(model.num_timesteps)"
    )
    assert python_output(code, timeout=300) == "256"
