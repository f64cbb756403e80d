"""The imitation warm start, the force level's teacher and the error-integral observation field."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents.action_levels import INTEGRAL_FIELD_SCALE, CurrentsAction, ForceAction, ResidualAction
from baselines import PidSqpPolicy
from eddy_gym.evaluation import evaluate

HOLD = {"trajectory": "hold", "trajectory_kwargs": {"duration": 20.0}}


def test_the_force_teacher_is_the_pid_request_and_the_integral_field_is_its_integral() -> None:
    env = ForceAction(gym.make("EddySphere-5coil-v0", **HOLD), ekf_estimate=True, error_integral=True)
    obs, _ = env.reset(seed=5)
    assert env.layout.fields[-1] == ("est_error_integral", 3, INTEGRAL_FIELD_SCALE)
    baseline, level = env.level.baseline, env.level
    for _ in range(90):
        teacher = level.teacher_actions()[0]
        expected = np.clip((baseline.desired_force()[0] - level.hover) / level.newtons_per_action, -1, 1)
        np.testing.assert_allclose(teacher, expected, rtol=0, atol=1e-6)
        np.testing.assert_allclose(
            env.layout.decode(obs)["est_error_integral"], -baseline.error_integral()[0], rtol=1e-5, atol=1e-9
        )
        obs, _, terminated, _, info = env.step(teacher)
        assert not terminated
    assert np.abs(baseline.error_integral()[0]).max() > 1e-6  # it integrated something
    # the teacher driving the force level holds the sample as the baseline does
    assert np.linalg.norm(info["position"] - info["reference"]) < 1e-3
    with pytest.raises(ValueError, match="currents level's teacher is the baseline controller: it needs ekf_estimate"):
        bare = CurrentsAction(gym.make("EddySphere-5coil-v0"))
        bare.reset(seed=0)
        bare.level.teacher_actions()
    res = ResidualAction(gym.make("EddySphere-5coil-v0"))
    res.reset(seed=0)
    np.testing.assert_array_equal(res.level.teacher_actions(), np.zeros((1, 3), np.float32))


def test_the_error_integral_needs_the_ekf_estimate() -> None:
    with pytest.raises(ValueError, match="error_integral integrates the EKF's est_error: it needs ekf_estimate"):
        ForceAction(gym.make("EddySphere-5coil-v0"), error_integral=True)
    with pytest.raises(ValueError, match="error_integral must be true or false, got 1"):
        ForceAction(gym.make("EddySphere-5coil-v0"), ekf_estimate=True, error_integral=1)


def test_the_imitation_warm_start_gives_a_force_agent_that_tracks_like_its_teacher(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    from agents.train import train
    from agents.trained_policy import load_policy

    overrides = [
        "n_envs=8", "n_steps=64", "batch_size=256", "n_epochs=1", "env_kwargs.trajectory_kwargs.duration=20.0",
        "env_kwargs.randomize=false",
        "env_wrapper=[{agents.action_levels.ForceAction: {ekf_estimate: true, error_integral: true}}]",
    ]  # fmt: skip
    meta = train(
        "ppo", action="force", timesteps=512, seed=3, out=tmp_path, overrides=overrides, eval_every=0,
        eval_trials=1, progress=False, imitation_steps=16000, log=lambda _: None,
        validation_trajectory={"trajectory": "hold", "trajectory_kwargs": {"duration": 4.0, "settle": 2.0}},
    )  # fmt: skip
    warm = meta["training"]["imitation"]
    assert warm["samples"] == 16000 and warm["actor_mse_after"] < 0.05 * warm["actor_mse_before"]
    assert warm["critic_mse_after"] < 0.5 * warm["critic_mse_before"]  # the critic learned the returns too
    rows = (tmp_path / "evaluations.csv").read_text().splitlines()
    assert rows[1].startswith("0,")  # the warm-started model is evaluated before training
    assert "imitation_steps: 16000" in (tmp_path / "config.yml").read_text()
    kwargs = {"trajectory": "hold", "trials": 2, "seed": 3, "progress": False, "keep_telemetry": False}
    env_kwargs = {"trajectory_kwargs": HOLD["trajectory_kwargs"]}
    agent = evaluate(load_policy(tmp_path / "model.zip", trajectory="hold"), env_kwargs=env_kwargs, **kwargs)
    teacher = evaluate(PidSqpPolicy("5coil"), env_kwargs=env_kwargs, **kwargs)
    assert agent.summary()["lost_trials"] == 0
    assert agent.summary()["rmse_mm"]["mean"] < 1.5 * teacher.summary()["rmse_mm"]["mean"]


def test_bad_imitation_settings_are_refused(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    from agents.train import train

    with pytest.raises(ValueError, match="imitation warm start fits a PPO actor-critic: use --algo ppo, got sac"):
        train("sac", action="force", timesteps=8, out=tmp_path, imitation_steps=100, progress=False)
    with pytest.raises(ValueError, match="currents level's teacher is the baseline controller: imitation needs"):
        train(
            "ppo", action="currents", timesteps=8, out=tmp_path, imitation_steps=100, progress=False,
            overrides=["env_wrapper=agents.action_levels.CurrentsAction"],
        )  # fmt: skip
    with pytest.raises(ValueError, match="imitation steps must be an integer >= 0, got -1"):
        train("ppo", action="force", timesteps=8, out=tmp_path, imitation_steps=-1, progress=False)


def test_the_currents_teacher_driving_the_level_is_exactly_the_baseline() -> None:
    plain = gym.make("EddySphere-5coil-v0", **HOLD)
    wrapped = CurrentsAction(gym.make("EddySphere-5coil-v0", **HOLD), ekf_estimate=True, include_time=True)
    policy = PidSqpPolicy("5coil")
    obs, _ = plain.reset(seed=6)
    wrapped.reset(seed=6)
    for k in range(120):
        action, _ = policy.predict(obs, episode_start=k == 0)
        teacher = wrapped.level.teacher_actions()[0]
        np.testing.assert_array_equal(wrapped.level.teacher_actions()[0], teacher)  # asked twice: the same
        np.testing.assert_allclose(teacher, action, rtol=0, atol=1e-6)
        obs, *_ = plain.step(action)
        wrapped.step(teacher)


def test_the_force_teacher_driving_the_level_is_the_baseline_started_at_zero_currents() -> None:
    """Why the force level tracks better than the shipped baseline: it starts its min-delta
    allocation from the env's zero currents, not from the stiffest island (docs/results.md)."""

    class Recorder(gym.Wrapper):  # the currents the level sends to the env
        def step(self, action):
            self.sent = np.asarray(action).copy()
            return self.env.step(action)

    plain = gym.make("EddySphere-5coil-v0", **HOLD)
    inner = Recorder(gym.make("EddySphere-5coil-v0", **HOLD))
    wrapped = ForceAction(inner)
    policy = PidSqpPolicy("5coil", trajectory="hold", start="zero")
    island = PidSqpPolicy("5coil", trajectory="hold")
    obs, _ = plain.reset(seed=6)
    wrapped.reset(seed=6)
    apart = 0.0
    for k in range(120):
        action, _ = policy.predict(obs, episode_start=k == 0)
        other, _ = island.predict(obs, episode_start=k == 0)
        apart = max(apart, float(np.max(np.abs(other - action))))
        wrapped.step(wrapped.level.teacher_actions()[0])
        np.testing.assert_allclose(inner.sent, action, rtol=0, atol=1e-6, err_msg=f"update {k}")
        obs, *_ = plain.step(action)
    assert apart > 0.1  # the island start runs other currents: the comparison has teeth


def test_the_critic_targets_restart_at_episode_ends_and_distrust_cut_returns() -> None:
    from agents.imitation import return_targets

    r = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0], [4.0, 1.0], [5.0, 1.0]])
    dones = np.array([[0, 0], [1, 0], [0, 1], [0, 0], [0, 0]], bool)  # env 0 ends at 1; env 1 is truncated at 2
    truncated = np.array([[0, 0], [0, 0], [0, 1], [0, 0], [0, 0]], bool)
    g, keep = return_targets(r, dones, truncated, gamma=0.5, tail=2)
    np.testing.assert_allclose(g[:, 0], [1 + 0.5 * 2, 2, 3 + 0.5 * 4 + 0.25 * 5, 4 + 0.5 * 5, 5])
    np.testing.assert_allclose(g[:, 1], [1 + 0.5 + 0.25, 1 + 0.5, 1, 1 + 0.5, 1])
    # env 0: its first episode terminates (complete returns); its second runs into the rollout's end
    np.testing.assert_array_equal(keep[:, 0], [True, True, True, False, False])
    # env 1: steps 1 and 2 lie within 2 steps of its truncation, steps 3 and 4 of the rollout's end
    np.testing.assert_array_equal(keep[:, 1], [True, False, False, False, False])
