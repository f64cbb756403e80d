"""Action levels: the force and residual wrappers, against the env checkers and the baseline."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.action_levels import FORCE_FIELD_SCALE, ForceAction, ResidualAction
from baselines import PidSqpPolicy
from eddy_gym.policy import EnvSpec

HOLD = {"trajectory": "hold", "trajectory_kwargs": {"duration": 20.0}}


@pytest.mark.parametrize("wrapper", [ForceAction, ResidualAction])
def test_the_wrappers_pass_both_env_checkers(wrapper) -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the checker's note that a wrapped env is not its unwrapped self is the point here
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version.*")
        check_env(wrapper(gym.make("EddySphere-5coil-v0").unwrapped), skip_render_check=True)
        sb3_checker.check_env(wrapper(gym.make("EddySphere-5coil-v0").unwrapped), warn=True)


@pytest.mark.parametrize("strategy", ["min-delta", "min-power"])
def test_a_zero_residual_is_exactly_the_baseline(strategy: str) -> None:
    plain = gym.make("EddySphere-5coil-v0", **HOLD)
    wrapped = ResidualAction(gym.make("EddySphere-5coil-v0", **HOLD), strategy=strategy, trajectory="hold")
    policy = PidSqpPolicy("5coil", strategy, trajectory="hold", compiled=False)
    obs, _ = plain.reset(seed=4)
    wobs, _ = wrapped.reset(seed=4)
    layout = wrapped.layout
    for k in range(240):
        action, _ = policy.predict(obs, episode_start=k == 0)
        np.testing.assert_array_equal(wobs[: obs.shape[0]], obs)
        np.testing.assert_allclose(
            layout.decode(wobs)["force_request"], policy.controller.force_desired, rtol=1e-6, atol=1e-12
        )
        obs, _, _, _, info = plain.step(action)
        wobs, _, _, _, winfo = wrapped.step(np.zeros(3, np.float32))
        np.testing.assert_array_equal(winfo["currents_commanded"], info["currents_commanded"])
    assert abs(info["position"][2] - 0.025) < 0.003  # the baseline held the sample


def test_the_residual_moves_the_force_request_by_its_scale() -> None:
    env = ResidualAction(gym.make("EddySphere-5coil-v0", **HOLD), residual_scale=2e-5, trajectory="hold")
    env.reset(seed=1)
    request = env.force_request
    at = env._ctrl.ekf.x[:3].copy()  # where the allocation is made: the estimate before the step
    env.step(np.array([1.0, 0.0, -1.0], np.float32))
    result = env._ctrl.result
    assert result.success
    np.testing.assert_allclose(
        env.baseline.allocator.force(at, result.currents), request + 2e-5 * np.array([1.0, 0.0, -1.0]), atol=1e-10
    )
    assert EnvSpec.of(env).layout[-1] == ("force_request", 3, FORCE_FIELD_SCALE)


def test_a_force_level_pd_controller_holds_the_sample() -> None:
    env = ForceAction(gym.make("EddySphere-5coil-v0", **HOLD), force_scale=1e-4)
    obs, info = env.reset(seed=2)
    layout = env.layout
    errors = []
    for k in range(600):  # 20 s of a hand-written PD in force space (no estimator: noisy velocity, weak gains)
        d = layout.decode(obs)
        a = np.clip(0.1 * d["pos_error"] / 1e-3 - 0.02 * d["meas_vel"] / 1e-3, -1, 1)
        obs, _, terminated, truncated, info = env.step(a.astype(np.float32))
        assert not terminated
        if k >= 300:
            errors.append(np.linalg.norm(info["position"] - info["reference"]))
    assert np.sqrt(np.mean(np.square(errors))) < 2.5e-3


def test_bad_actions_and_scales_are_refused() -> None:
    env = ForceAction(gym.make("EddySphere-5coil-v0"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must have 3 entries"):
        env.step(np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="must be finite"):
        env.step(np.array([np.nan, 0, 0], np.float32))
    with pytest.raises(ValueError, match="residual_scale must be finite and > 0"):
        ResidualAction(gym.make("EddySphere-5coil-v0"), residual_scale=0.0)
