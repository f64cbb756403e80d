"""The policy contract: EnvSpec and its check, the action conversion, and controllers that reset only when told."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import eddy_gym
from baselines import OpenLoopPolicy, PidSqpPolicy
from eddy_gym.policy import EnvSpec, EstimatingPolicy, Policy, actions_to_currents, check_spec, currents_to_actions

from .helpers import python_output


def test_env_spec_of_single_vector_and_wrapped_envs_agree() -> None:
    single = EnvSpec.of(gym.make("EddySphere-5coil-v0"))
    vec = EnvSpec.of(gym.make_vec("EddySphere-5coil-v0", num_envs=2, vectorization_mode="vector_entry_point"))
    wrapped = EnvSpec.of(gym.wrappers.ClipAction(gym.make("EddySphere-5coil-v0")))
    assert single == vec == wrapped
    assert single.n_coils == 5 and single.current_limit == 100.0 and single.control_hz == 30.0
    assert [f[0] for f in single.layout][:3] == ["meas_pos", "meas_vel", "pos_error"]
    assert EnvSpec.from_dict(single.to_dict()) == single


def test_a_wrapper_with_its_own_layout_gives_the_spec_its_layout() -> None:
    env = gym.make("EddySphere-5coil-v0")

    class WithForce(gym.ObservationWrapper):
        def __init__(self, env: gym.Env) -> None:
            super().__init__(env)
            self.layout = env.unwrapped.layout.with_extras([("force_request", 3, 1e-4)])
            self.observation_space = self.layout.space()

        def observation(self, obs: np.ndarray) -> np.ndarray:
            return np.concatenate([obs, np.zeros(3, np.float32)])

    spec = EnvSpec.of(WithForce(env))
    assert spec.layout[-1] == ("force_request", 3, 1e-4)
    assert "observation layout" in EnvSpec.of(env).mismatch(spec)


@pytest.mark.parametrize(
    ("make_policy", "make_env", "message"),
    [
        (lambda: PidSqpPolicy("5coil"), lambda: gym.make("EddySphere-4coil-v0"), "system"),
        (lambda: PidSqpPolicy("5coil", control_hz=60), lambda: gym.make("EddySphere-5coil-v0"), "control rate 60 Hz"),
        (lambda: PidSqpPolicy("5coil"), lambda: gym.make("EddySphere-5coil-v0", control_hz=60), "control rate 30 Hz"),
    ],
)
def test_a_policy_built_for_another_env_is_refused_in_one_line(make_policy, make_env, message: str) -> None:
    policy, env = make_policy(), make_env()
    with pytest.raises(ValueError, match=message) as info:
        check_spec(policy, EnvSpec.of(env))
    assert "\n" not in str(info.value) and "cannot run on this env" in str(info.value)


def test_evaluate_refuses_a_mismatched_policy_before_the_first_step() -> None:
    from eddy_gym.evaluation import evaluate

    policy = PidSqpPolicy("5coil", control_hz=60)
    calls = []
    policy.predict = lambda *a, **k: calls.append(1)  # type: ignore[method-assign]
    with pytest.raises(ValueError, match="control rate"):
        evaluate(policy, "5coil", "cube", trials=1, progress=False)
    assert not calls


def test_a_policy_without_a_spec_is_not_checked() -> None:
    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(5, np.float32), None

        def reset(self, mask=None) -> None:
            pass

    assert check_spec(Zero(), EnvSpec.of(gym.make("EddySphere-5coil-v0"))) is not None
    assert isinstance(Zero(), Policy) and not isinstance(Zero(), EstimatingPolicy)


def test_action_conversion_round_trips_and_clips() -> None:
    a = np.array([-2.0, -1.0, -0.25, 0.0, 0.5, 1.0, 3.0])
    cur = actions_to_currents(a, 100.0)
    np.testing.assert_array_equal(cur, [-100, -100, -25, 0, 50, 100, 100])
    back = currents_to_actions(cur, 100.0)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, np.clip(a, -1, 1).astype(np.float32))


def test_the_env_uses_the_one_conversion() -> None:
    env = gym.make("EddySphere-5coil-v0")
    env.reset(seed=0)
    a = np.array([0.3, -1.7, 0.0, 2.0, -0.4], np.float32)
    _, _, _, _, info = env.step(a)
    np.testing.assert_array_equal(info["currents_commanded"], actions_to_currents(a.astype(float), 100.0))


def _obs_sequence(steps: int = 30) -> list[np.ndarray]:
    env = gym.make("EddySphere-5coil-v0")
    policy = PidSqpPolicy("5coil")
    obs, _ = env.reset(seed=5)
    out = [obs]
    for k in range(steps):
        action, _ = policy.predict(obs, episode_start=k == 0)
        obs, *_ = env.step(action)
        out.append(obs)
    return out


def test_a_controller_never_resets_because_the_observed_time_is_zero() -> None:
    """Mid-episode observations whose time field reads 0 must not restart the controller."""
    seq = _obs_sequence()
    layout = eddy_gym.EddySphereEnv().layout
    zeroed = [o.copy() for o in seq]
    for o in zeroed[1:]:
        o[layout.slices["time"]] = 0.0
    a, b = PidSqpPolicy("5coil"), PidSqpPolicy("5coil")
    acts_a = [a.predict(o, episode_start=k == 0)[0] for k, o in enumerate(seq)]
    acts_b = [b.predict(o, episode_start=k == 0)[0] for k, o in enumerate(zeroed)]
    fresh = PidSqpPolicy("5coil")
    restarted = fresh.predict(zeroed[20], episode_start=True)[0]
    # min-delta does not use the time: a controller that kept its state acts as the one with the true time
    np.testing.assert_array_equal(np.array(acts_a), np.array(acts_b))
    assert not np.allclose(acts_b[20], restarted)  # a restart there would have acted differently


def test_reset_with_a_mask_restarts_only_those_rows() -> None:
    seq = _obs_sequence(20)
    batch = [np.stack([o, o]) for o in seq]
    policy = PidSqpPolicy("5coil")
    for k, o in enumerate(batch[:15]):
        policy.predict(o, episode_start=k == 0)
    policy.reset(np.array([False, True]))
    acts, _ = policy.predict(batch[15])
    single = PidSqpPolicy("5coil")
    restarted, _ = single.predict(seq[15], episode_start=True)
    np.testing.assert_array_equal(acts[1], restarted)
    assert not np.allclose(acts[0], acts[1])


def test_a_batch_of_another_size_is_refused_unless_every_row_starts() -> None:
    seq = _obs_sequence(3)
    policy = PidSqpPolicy("5coil")
    policy.predict(np.stack([seq[0]] * 3), episode_start=True)
    with pytest.raises(ValueError, match="batch of 2 observations, but the policy holds 3 controllers"):
        policy.predict(np.stack([seq[1]] * 2))
    acts, _ = policy.predict(np.stack([seq[1]] * 2), episode_start=True)
    assert acts.shape == (2, 5)
    policy.reset()
    assert policy.predict(seq[2])[0].shape == (5,)


def test_baselines_follow_the_protocol_and_report_estimates() -> None:
    seq = _obs_sequence(5)
    pid, open_loop = PidSqpPolicy("5coil"), OpenLoopPolicy("5coil")
    for p in (pid, open_loop):
        assert isinstance(p, Policy) and p.supports_batch
    pid.predict(np.stack(seq[:2]), episode_start=True)
    est = pid.position_estimate()
    layout = eddy_gym.EddySphereEnv().layout
    assert est.shape == (2, 3) and np.allclose(est, layout.decode(np.stack(seq[:2]))["meas_pos"], atol=2e-3)
    open_loop.predict(seq[0], episode_start=True)
    assert open_loop.position_estimate() is None


def test_the_policy_module_is_light() -> None:
    code = (
        "import sys, eddy_gym.policy; "
        "heavy = [m for m in ('numba', 'scipy', 'matplotlib', 'torch', 'eddy_gym.envs.simulation') if m in sys.modules]; "
        "print(heavy)"
    )
    assert python_output(code) == "[]"
