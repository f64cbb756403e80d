"""Action levels: the wrappers against the env checkers and the baseline; the batched twin."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.action_levels import FORCE_FIELD_SCALE, CurrentsAction, ForceAction, LevelWrapper, ResidualAction
from baselines import PidSqpPolicy
from eddy_gym.policy import EnvSpec

HOLD = {"trajectory": "hold", "trajectory_kwargs": {"duration": 20.0}}


@pytest.mark.parametrize(
    "wrap",
    [
        lambda e: ForceAction(e),
        lambda e: ResidualAction(e),
        lambda e: CurrentsAction(e, ekf_estimate=True, frame_stack=3),
        lambda e: ResidualAction(e, ekf_estimate=True, frame_stack=2),
    ],
    ids=["force", "residual", "currents-ekf-stack", "residual-ekf-stack"],
)
def test_the_wrappers_pass_both_env_checkers(wrap) -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the checker's note that a wrapped env is not its unwrapped self is the point here
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version.*")
        check_env(wrap(gym.make("EddySphere-5coil-v0").unwrapped), skip_render_check=True)
        sb3_checker.check_env(wrap(gym.make("EddySphere-5coil-v0").unwrapped), warn=True)


@pytest.mark.parametrize(
    "strategy, observer", [("min-delta", "paper"), ("min-power", "paper"), ("min-delta", "force-scale")]
)
def test_a_zero_residual_is_exactly_the_baseline(strategy: str, observer: str) -> None:
    plain = gym.make("EddySphere-5coil-v0", **HOLD)
    wrapped = ResidualAction(
        gym.make("EddySphere-5coil-v0", **HOLD), strategy=strategy, trajectory="hold", observer=observer,
        include_time=True,
    )  # fmt: skip
    # the per-row reference path
    policy = PidSqpPolicy("5coil", strategy, trajectory="hold", compiled=False, observer=observer)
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
        np.testing.assert_allclose(winfo["currents_commanded"], info["currents_commanded"], rtol=0, atol=1e-9)
    assert abs(info["position"][2] - 0.025) < 0.003  # the baseline held the sample


def test_the_residual_moves_the_force_request_by_its_scale() -> None:
    env = ResidualAction(gym.make("EddySphere-5coil-v0", **HOLD), residual_scale=2e-5, trajectory="hold")
    env.reset(seed=1)
    request = env.force_request
    baseline = env.level.baseline
    at = baseline.position_estimate()[0]  # where the allocation is made: the estimate before the step
    _, _, _, _, info = env.step(np.array([1.0, 0.0, -1.0], np.float32))
    force = baseline.allocator.force(at, info["currents_commanded"])
    np.testing.assert_allclose(force, request + 2e-5 * np.array([1.0, 0.0, -1.0]), atol=1e-10)
    assert EnvSpec.of(env).layout[-1] == ("force_request", 3, FORCE_FIELD_SCALE)


def test_under_the_force_scale_observer_the_corrected_request_is_divided_by_the_gain() -> None:
    env = ResidualAction(
        gym.make("EddySphere-5coil-v0", **HOLD), residual_scale=2e-5, trajectory="hold", observer="force-scale"
    )
    env.reset(seed=1)
    baseline = env.level.baseline
    for _ in range(60):  # 2 s: the gain estimate moves off its prior of 1
        env.step(np.zeros(3, np.float32))
    request, gain = env.force_request, baseline.force_scale_estimate()[0]
    assert abs(gain - 1.0) > 1e-4
    at = baseline.position_estimate()[0]
    _, _, _, _, info = env.step(np.array([1.0, 0.0, -1.0], np.float32))
    force = baseline.allocator.force(at, info["currents_commanded"])
    np.testing.assert_allclose(force, (request + 2e-5 * np.array([1.0, 0.0, -1.0])) / gain, atol=1e-10)
    assert env.level.kwargs["observer"] == "force-scale"
    assert "observer" not in ResidualAction(gym.make("EddySphere-5coil-v0")).level.kwargs  # older models' form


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


def test_the_force_level_commands_the_asked_force() -> None:
    env = ForceAction(gym.make("EddySphere-5coil-v0", **HOLD), force_scale=1e-4)
    obs, _ = env.reset(seed=3)
    for a in ([0.0, 0.0, 0.0], [0.2, -0.1, 0.3]):
        at = env.level.baseline.position_estimate()[0]  # where the level allocates: the EKF's estimate
        assert np.linalg.norm(at - env.layout.decode(obs)["meas_pos"]) < 1e-3
        obs, _, _, _, info = env.step(np.array(a, np.float32))
        force = env.level.baseline.allocator.force(at, info["currents_commanded"])
        np.testing.assert_allclose(force, env.level.hover + 1e-4 * np.array(a), atol=1e-10)


def test_the_ekf_estimate_and_frame_stack_fields() -> None:
    env = CurrentsAction(gym.make("EddySphere-5coil-v0", **HOLD), ekf_estimate=True, frame_stack=3)
    size = env.layout.size
    assert env.observation_space.shape == (3 * size,)
    assert [f[0] for f in env.layout.fields[-2:]] == ["est_error", "est_vel"]
    obs, _ = env.reset(seed=0)
    frames = obs.reshape(3, size)
    np.testing.assert_array_equal(frames[0], frames[2])  # the first observation fills the stack
    history = [frames[2]]
    for _ in range(4):
        obs, _, _, _, info = env.step(np.zeros(5, np.float32))
        frames = obs.reshape(3, size)
        np.testing.assert_array_equal(frames[:2], np.stack(history[-2:]) if len(history) >= 2 else frames[:2])
        history.append(frames[2])
    d = env.layout.decode(frames[2])
    estimate = env.level.baseline.state_estimate()[0]
    np.testing.assert_allclose(d["est_error"], info["reference"] - estimate[:3], atol=2e-7)
    assert np.linalg.norm(d["est_error"] - (info["reference"] - info["position"])) < 1e-3  # the EKF tracks


def test_bad_actions_scales_and_options_are_refused() -> None:
    env = ForceAction(gym.make("EddySphere-5coil-v0"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must have 3 entries"):
        env.step(np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="must be finite"):
        env.step(np.array([np.nan, 0, 0], np.float32))
    with pytest.raises(ValueError, match="residual_scale must be finite and > 0"):
        ResidualAction(gym.make("EddySphere-5coil-v0"), residual_scale=0.0)
    with pytest.raises(ValueError, match="unknown observer 'kalman'; choose one of"):
        ResidualAction(gym.make("EddySphere-5coil-v0"), observer="kalman")
    with pytest.raises(ValueError, match="residual-level setting; the force level takes 'paper'"):
        LevelWrapper(gym.make("EddySphere-5coil-v0"), level="force", observer="force-scale")
    with pytest.raises(ValueError, match="unknown action level 'torque'"):
        LevelWrapper(gym.make("EddySphere-5coil-v0"), level="torque")
    with pytest.raises(ValueError, match="frame_stack must be an integer"):
        CurrentsAction(gym.make("EddySphere-5coil-v0"), frame_stack=0)
    with pytest.raises(RuntimeError, match="reset"):
        ForceAction(gym.make("EddySphere-5coil-v0")).step(np.zeros(3, np.float32))


@pytest.mark.parametrize(
    "level, kwargs",
    [
        ("residual", {"ekf_estimate": True, "frame_stack": 2}),
        ("residual", {"observer": "force-scale"}),
        ("residual", {"observer": "force-scale", "observer_gain": True, "privileged": True}),
        ("force", {}),
        ("currents", {"frame_stack": 2}),
    ],
)
def test_the_batched_level_env_equals_dummy_vec_env_of_wrappers(level: str, kwargs: dict) -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.vec_env import EddyVecEnv, LevelVecEnv

    n, env_kwargs = 3, {"trajectory": "hold", "trajectory_kwargs": {"duration": 11.0}, "randomize": "wide"}
    if kwargs.get("privileged"):
        env_kwargs["privileged"] = True
    ours = LevelVecEnv(EddyVecEnv("EddySphere-5coil-v0", num_envs=n, **env_kwargs), level, **kwargs)
    theirs = DummyVecEnv(
        [lambda: LevelWrapper(gym.make("EddySphere-5coil-v0", **env_kwargs), level, **kwargs) for _ in range(n)]
    )
    assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space
    ours.seed(7)
    theirs.seed(7)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    rng = np.random.default_rng(1)
    ends = 0
    for k in range(400):
        scale = 0.9 if level == "currents" else 1.0
        actions = rng.uniform(-scale, scale, (n, ours.action_space.shape[0])).astype(np.float32)
        o1, r1, d1, i1 = ours.step(actions)
        o2, r2, d2, i2 = theirs.step(actions)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6, err_msg=f"step {k}")
        np.testing.assert_allclose(r1, r2, rtol=1e-6)
        np.testing.assert_array_equal(d1, d2)
        for a, b in zip(i1, i2):
            if "terminal_observation" in b:
                np.testing.assert_allclose(a["terminal_observation"], b["terminal_observation"], rtol=0, atol=1e-6)
                ends += 1
    assert ends >= 1  # the auto-reset path (and the peeked terminal observation) was exercised


def test_the_time_field_reads_zero_unless_asked_for() -> None:
    env = gym.make("EddySphere-5coil-v0", **HOLD)
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(np.zeros(5, np.float32))
    for include_time, expected in ((False, 0.0), (True, 40 / 30)):
        wrapped = CurrentsAction(gym.make("EddySphere-5coil-v0", **HOLD), include_time=include_time)
        wobs, _ = wrapped.reset(seed=0)
        for _ in range(40):
            wobs, *_ = wrapped.step(np.zeros(5, np.float32))
        assert wrapped.layout.decode(wobs)["time"] == pytest.approx(expected, abs=1e-5)
        others = [n for n, _, _ in wrapped.layout.fields if n != "time"]
        for name in others:
            np.testing.assert_array_equal(wrapped.layout.decode(wobs)[name], env.unwrapped.layout.decode(obs)[name])


def test_a_level_by_name_is_its_own_class_and_the_wrappers_record_every_option() -> None:
    import pickle

    from agents.action_levels import LEVEL_CLASSES, OPTION_KEYS, ActionLevel, ForceLevel, ObservationOptions

    for name, cls in LEVEL_CLASSES.items():
        level = ActionLevel(name, "5coil", 100.0, ObservationOptions(ekf_estimate=True))
        assert type(level) is cls and level.level == name
        assert type(pickle.loads(pickle.dumps(level))) is cls
    with pytest.raises(ValueError, match=r"unknown action level 'torque'; choose one of \['currents', 'force'"):
        ActionLevel("torque", "5coil", 100.0)
    with pytest.raises(ValueError, match="ForceLevel is the 'force' level, got level='residual'"):
        ForceLevel("residual", "5coil", 100.0)
    with pytest.raises(ValueError, match="observer='force-scale' is a residual-level setting; the force level takes"):
        ActionLevel("force", "5coil", 100.0, observer="force-scale")
    defaults = {k: getattr(ObservationOptions(), k) for k in OPTION_KEYS}
    assert ForceAction(gym.make("EddySphere-5coil-v0"), frame_stack=2)._saved_kwargs == {
        "force_scale": 1e-4,
        **defaults,
        "frame_stack": 2,
    }
    assert list(ResidualAction(gym.make("EddySphere-5coil-v0"))._saved_kwargs) == [
        "residual_scale",
        "strategy",
        "trajectory",
        "observer",
        "tuning",
        *OPTION_KEYS,
    ]
    assert CurrentsAction(gym.make("EddySphere-5coil-v0"))._saved_kwargs == defaults
    assert LevelWrapper(gym.make("EddySphere-5coil-v0"), "force", force_scale=2e-4)._saved_kwargs == {
        "level": "force",
        **defaults,
        "force_scale": 2e-4,
    }
    with pytest.raises(TypeError, match="gain"):
        ForceAction(gym.make("EddySphere-5coil-v0"), gain=2)
