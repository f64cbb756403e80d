"""The Gymnasium environments (docs/env.md): API conformance, spaces, errors, reward, variation."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import eddy_gym
from eddy_gym.plant.actuators import ActuatorParams
from eddy_gym.plant.randomization import DomainRandomization, TrialVariation, reset_draws, sample_episodes
from eddy_gym.plant.sample import SphereSample
from eddy_gym.sensing.cameras import CameraNoise

from .helpers import python_output

ENV_IDS = ["EddySphere-5coil-v0", "EddySphere-4coil-v0"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env_passes(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(gym.make(env_id).unwrapped, skip_render_check=True)
        check_env(gym.make(env_id, randomize=True).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env_passes(env_id: str) -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")  # the rl extra
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(gym.make(env_id).unwrapped, warn=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_defaults_of_make(env_id: str) -> None:
    env = gym.make(env_id)
    inner = env.unwrapped
    assert env.spec.max_episode_steps is None  # the env truncates itself at its trajectory's end
    assert inner.max_episode_steps == 3270  # 109 s x 30 Hz
    n = 5 if "5coil" in env_id else 4
    assert env.action_space == gym.spaces.Box(-1, 1, (n,), np.float32)
    assert env.observation_space.shape == (18 + n,) and env.observation_space.dtype == np.float32
    assert inner.trajectory.name == "cube" and inner.sim.domain is None and inner.control_hz == 30
    assert inner.metadata["render_fps"] == 30 and set(inner.metadata["render_modes"]) == {"rgb_array", "human"}


def test_make_with_module_prefix_works_without_importing_eddy_gym() -> None:
    code = (
        "import gymnasium as gym, sys; "
        "assert 'eddy_gym' not in sys.modules; "
        "env = gym.make('eddy_gym:EddySphere-4coil-v0'); obs, _ = env.reset(seed=0); print(obs.shape)"
    )
    assert python_output(code) == "(22,)"


def rollout(env: gym.Env, seed: int, steps: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    out, pos = [obs], []
    for k in range(steps):
        obs, _, terminated, truncated, info = env.step(actions[k])
        out.append(obs)
        pos.append(info["position"])
        if terminated or truncated:
            break
    return np.array(out), np.array(pos)


def test_same_seed_same_rollout_and_different_seed_different() -> None:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.4, 0.4, (60, 5)).astype(np.float32)
    env = gym.make("EddySphere-5coil-v0", randomize=True)
    a = rollout(env, 5, 60, actions)
    b = rollout(gym.make("EddySphere-5coil-v0", randomize=True), 5, 60, actions)
    c = rollout(env, 6, 60, actions)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1][:5], c[1][:5])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad: float) -> None:
    env = gym.make("EddySphere-5coil-v0")
    env.reset(seed=0)
    action = np.zeros(5, np.float32)
    action[2] = bad
    with pytest.raises(ValueError, match=r"actions must be finite.*allowed: \[-1, 1\]"):
        env.step(action)
    # the compiled step checks every action before it changes anything: the refused step left no trace
    ok = np.full(5, 0.2, np.float32)
    after = env.step(ok)
    fresh = gym.make("EddySphere-5coil-v0")
    fresh.reset(seed=0)
    again = fresh.step(ok)
    np.testing.assert_array_equal(after[0], again[0])
    assert after[4]["time"] == again[4]["time"] == pytest.approx(1 / 30)
    # nor any draw from the episode's generator: a reset right after a refused first step (the step that
    # draws the episode's first block of noise) starts the episode a clean env starts
    refused = gym.make("EddySphere-5coil-v0", randomize="wide")
    refused.reset(seed=3)
    with pytest.raises(ValueError, match="actions must be finite"):
        refused.step(action)
    clean = gym.make("EddySphere-5coil-v0", randomize="wide")
    clean.reset(seed=3)
    (o1, i1), (o2, i2) = refused.reset(), clean.reset()
    np.testing.assert_array_equal(o1, o2)
    assert i1["plant"] == i2["plant"]


def test_each_steps_info_stays_valid_after_later_steps_and_resets() -> None:
    """Wrappers keep infos (Monitor, an autoreset's final info): no later step or reset may change one,
    and changing one (its arrays, its plant dict) changes no other."""
    env = gym.make("EddySphere-5coil-v0", randomize="wide")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    kept: list[tuple[dict, dict]] = []
    for k in range(120):
        _, _, te, tr, info = env.step(rng.uniform(-0.5, 0.5, 5).astype(np.float32))
        snapshot = {key: (dict(v) if isinstance(v, dict) else np.copy(v)) for key, v in info.items()}
        kept.append((info, snapshot))
        if te or tr or k == 60:
            env.reset()
    for info, snapshot in kept:
        for key, value in snapshot.items():
            if isinstance(value, dict):
                assert info[key] == value, key
            else:
                np.testing.assert_array_equal(info[key], value, err_msg=key)
    first, second = kept[0][0], kept[1][0]
    assert first["plant"] == second["plant"]  # one episode: the same parameters ...
    first["plant"]["force_scale"] = -1.0
    first["position"][:] = np.nan
    assert second["plant"]["force_scale"] != -1.0  # ... in dicts of their own
    _, _, _, _, info = env.step(np.zeros(5, np.float32))
    assert info["plant"]["force_scale"] != -1.0 and np.all(np.isfinite(info["position"]))
    assert kept[61][0]["plant"] != kept[0][0]["plant"]  # a reset drew new parameters


def test_out_of_range_actions_are_clipped() -> None:
    env = gym.make("EddySphere-5coil-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([3.0, -7.0, 0.5, 0, 0], np.float32))
    np.testing.assert_allclose(info["currents_commanded"], [100, -100, 50, 0, 0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"trajectory": "spiral"},
            r"unknown trajectory 'spiral'; choose one of \['cube', 'excite', 'hold', 'random'\]",
        ),
        ({"system": "3coil"}, r"unknown coil system '3coil'.*\['4coil', '5coil'\]"),
        ({"control_hz": -5}, r"control_hz must be finite and in \(0, 10000\] Hz"),
        ({"force_convention": "double"}, r"unknown force convention 'double'; choose one of \['correct', 'paper'\]"),
        ({"randomize": "yes"}, r"randomize must be a bool, one of \['default', 'wide'\] or a DomainRandomization"),
        ({"render_mode": "ascii"}, r"unknown render_mode 'ascii'; choose one of \['rgb_array', 'human'\]"),
        ({"substeps": 0}, r"substeps must be an integer in \[1, 1000\]"),
    ],
)
def test_bad_arguments_raise_listing_valid_choices(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gym.make("EddySphere-5coil-v0", **kwargs)


def test_bad_reset_options() -> None:
    env = gym.make("EddySphere-5coil-v0")
    with pytest.raises(ValueError, match=r"unknown reset options \['speed'\]"):
        env.reset(options={"speed": 1})
    with pytest.raises(ValueError, match="leaves less than one radius"):
        env.reset(options={"start": [0.0, 0.0, 0.005]})
    with pytest.raises(ValueError, match="'currents' must be 5 finite values within"):
        env.reset(options={"currents": [0, 0, 0, 0, 500]})
    with pytest.raises(ValueError, match="unknown trajectory 'loop'"):
        env.reset(options={"trajectory": "loop"})


def test_reset_options_and_trial_variation() -> None:
    env = gym.make("EddySphere-5coil-v0")
    _, info = env.reset(seed=0, options={"start": [0.001, 0.002, 0.03]})
    np.testing.assert_array_equal(info["position"], [0.001, 0.002, 0.03])
    starts, weights = [], []
    for seed in range(40):
        _, info = env.reset(seed=seed)
        starts.append(info["position"])
        weights.append(info["weight"])
    d = np.linalg.norm(np.array(starts) - [0, 0, 0.025], axis=1)
    assert d.max() <= 3e-3 and d.std() > 3e-4  # within 3 mm of the cube's start, varied
    w = np.array(weights) / 56e-6
    assert 0.85 < w.min() < 0.95 and 1.05 < w.max() < 1.15  # +-10% plus a little drift spread
    _, info = env.reset(seed=0, options={"trajectory": "hold"})
    assert env.unwrapped.trajectory.name == "hold"


def test_observation_decodes_to_what_info_reports() -> None:
    env = gym.make("EddySphere-5coil-v0")
    layout = env.unwrapped.layout
    obs, info = env.reset(seed=1)
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.1, -0.2, 0.3, 0, 0.4], np.float32))
    d = layout.decode(obs)
    np.testing.assert_allclose(d["meas_pos"], info["measurement"], atol=1e-7)
    np.testing.assert_allclose(d["ref_pos"], info["reference"], atol=1e-7)
    np.testing.assert_allclose(d["currents"], info["currents_commanded"], atol=1e-4)
    np.testing.assert_allclose(d["pos_error"], info["reference"] - info["measurement"], atol=1e-7)
    assert d["time"] == pytest.approx(info["time"], abs=1e-6)
    # the camera measurement is close to, but not, the true position (noise and one frame of latency)
    err = np.linalg.norm(info["measurement"] - info["position"])
    assert 0 < err < 2e-3


def test_reward_is_tracking_error_and_penalties() -> None:
    w = eddy_gym.envs.RewardWeights(tracking=2.0, power=0.5, current_change=0.25)
    env = gym.make("EddySphere-5coil-v0", reward=w)
    env.reset(seed=0, options={"start": [0.0, 0.0, 0.026]})
    a = np.array([0.2, 0, 0, 0, 0.6], np.float32)
    _, r, _, _, info = env.step(a)
    err_mm = np.linalg.norm(info["position"] - info["reference"]) * 1e3
    i = info["currents_commanded"]
    expected = -2.0 * err_mm - 0.5 * (i @ i) / (5 * 100**2) - 0.25 * (i @ i) / (5 * 100**2)
    assert r == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("horizon", [None, math.inf])
def test_losing_is_never_cheaper_than_finishing(horizon: float | None) -> None:
    """Default horizon: discounted at 0.99, losing costs more than the error cap held to the end;
    ``loss_horizon=inf``: also undiscounted."""
    kwargs = {} if horizon is None else {"reward": {"loss_horizon": horizon}}
    env = gym.make("EddySphere-5coil-v0", **kwargs)
    env.reset(seed=0)
    rewards = []
    while True:
        _, r, terminated, truncated, _ = env.step(np.zeros(5, np.float32))
        rewards.append(r)
        if terminated or truncated:
            break
    assert terminated
    steps, gamma = len(rewards), 0.99
    remaining = 3270 - steps + 1
    # at the loss: its cost beats holding the cap for every remaining update, discounted at 0.99
    assert rewards[-1] < -10.0 * sum(gamma**k for k in range(remaining))
    if horizon == math.inf:
        assert sum(rewards) < -10.0 * (3270 - steps)  # undiscounted too
    else:
        assert rewards[-1] >= -(100 + 10 * 100 + 10)  # a loss costs at most 1100 plus the step's tracking


def test_truncated_at_the_end_of_the_trajectory() -> None:
    env = eddy_gym.EddySphereEnv("5coil", trajectory="hold", trajectory_kwargs={"duration": 11.0})
    assert env.max_episode_steps == 330
    tank = eddy_gym.CoilSystem(
        "tank", eddy_gym.load_system("5coil").coils, workspace=np.array([[-1.0, 1], [-1, 1], [-1, 1]])
    )
    env = eddy_gym.EddySphereEnv(tank, trajectory="hold", trajectory_kwargs={"point": [0, 0, 0.5], "duration": 11.0})
    env.reset(seed=0)
    for k in range(330):
        _, _, terminated, truncated, _ = env.step(np.zeros(5, np.float32))
        assert truncated == (k == 329) and not terminated


def test_domain_randomization_samples_cover_their_ranges() -> None:
    dr = DomainRandomization()
    system = eddy_gym.load_system("5coil")
    nominal = system.source_positions
    parts = (SphereSample(), ActuatorParams(), CameraNoise(), TrialVariation())
    u = np.random.default_rng(0).random((60, reset_draws(system.n_coils, len(nominal))))
    ep = sample_episodes(u, system, *parts, domain=dr)
    moved = np.abs(ep.source_positions - nominal).max(axis=(1, 2))
    assert 0.5 <= ep.force_scale.min() < 0.65 and 1.6 < ep.force_scale.max() <= 2.0
    assert dr.radius[0] <= ep.radius.min() and ep.radius.max() <= dr.radius[1]
    assert set(ep.latency_frames.tolist()) == {1, 2} and ep.lag.min() >= 0.05 and ep.lag.max() <= 0.2
    assert 5e-4 < np.median(moved) < 6e-3
    off = ep.coupling - np.eye(5)
    assert np.std(off[:, -1, :-1]) > 2.0 * np.std(off[:, :-1, :-1])  # the last coil couples 3x more
    plain = sample_episodes(u, system, *parts)
    np.testing.assert_array_equal(plain.source_positions[0], nominal)
    assert np.all(plain.force_scale == 1.0) and np.all(plain.coupling == np.eye(5))
    spread = plain.weight_nominal / SphereSample().weight - 1.0
    assert np.abs(spread).max() <= TrialVariation().weight_spread and np.ptp(spread) > 0.1


def test_wide_randomization_is_wider_than_the_default() -> None:
    system = eddy_gym.load_system("5coil")
    u = np.random.default_rng(1).random((400, reset_draws(system.n_coils, len(system.source_positions))))
    parts = (SphereSample(), ActuatorParams(), CameraNoise(), TrialVariation())
    narrow = sample_episodes(u, system, *parts, domain=DomainRandomization())
    wide = sample_episodes(u, system, *parts, domain=DomainRandomization.wide())
    assert 0.008 <= wide.radius.min() < 0.0085 and 0.0115 < wide.radius.max() <= 0.012
    assert set(wide.latency_frames.tolist()) == {1, 2, 3}
    assert np.std(wide.source_positions - system.source_positions) > 2.5 * np.std(
        narrow.source_positions - system.source_positions
    )


def test_episode_length_follows_the_control_rate() -> None:
    assert gym.make("EddySphere-5coil-v0", control_hz=60).unwrapped.max_episode_steps == 6540  # 109 s at 60 Hz
    vec = gym.make_vec("EddySphere-5coil-v0", num_envs=2, vectorization_mode="vector_entry_point", control_hz=60)
    assert vec.unwrapped.sim.max_steps == 6540
    tank = eddy_gym.CoilSystem(
        "tank", eddy_gym.load_system("5coil").coils, workspace=np.array([[-1.0, 1], [-1, 1], [-1, 1]])
    )
    env = gym.make(
        "EddySphere-5coil-v0",
        system=tank,
        trajectory="hold",
        trajectory_kwargs={"point": [0, 0, 0.5], "duration": 11.0},
        control_hz=60,
    )
    env.reset(seed=0)
    for k in range(660):  # 11 s at 60 Hz, and not one step more
        _, _, terminated, truncated, _ = env.step(np.zeros(5, np.float32))
        assert truncated == (k == 659) and not terminated


def plant_force_errors(randomize: bool, seeds: range, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Relative difference between the force the plant applied (info) and the nominal system's force at the
    true position and actual currents (info), after a few steps of fixed actions; and the true weights."""
    system = eddy_gym.load_system("5coil")
    env = gym.make("EddySphere-5coil-v0", randomize=randomize)
    action = np.array([0.3, -0.2, 0.1, 0.2, 0.5], np.float32)
    errors, weights = [], []
    for seed in seeds:
        _, info = env.reset(seed=seed)
        weights.append(info["weight"])
        for _ in range(3):
            _, _, _, _, info = env.step(action)
        nominal = system.force(info["position"], info["currents"], alpha)
        assert np.linalg.norm(nominal) > 1e-6  # a force well above numerical noise to compare
        errors.append(np.linalg.norm(info["force"] - nominal) / np.linalg.norm(nominal))
    return np.array(errors), np.array(weights)


def test_domain_randomization_reaches_the_plant_force(alpha: float) -> None:
    plain, _ = plant_force_errors(False, range(6), alpha)
    randomized, _ = plant_force_errors(True, range(6), alpha)
    assert plain.max() < 1e-9  # without randomization the plant is the nominal system and sphere
    assert randomized.min() > 1e-6  # every randomized episode's plant differs from it
    assert randomized.max() > 0.2  # by the size of the force-scale range (0.5-2), not a hair


def test_domain_randomization_widens_the_true_weight(alpha: float) -> None:
    _, plain = plant_force_errors(False, range(20), alpha)
    _, randomized = plant_force_errors(True, range(20), alpha)
    assert np.std(randomized) > 1.5 * np.std(plain)  # 40-75 uN nominal range on top of the +-10% trial spread
    assert np.ptp(randomized) > np.ptp(plain)


def test_paper_force_convention_doubles_the_plant_force() -> None:
    forces = []
    for conv in ("correct", "paper"):
        env = eddy_gym.EddySphereEnv("5coil", force_convention=conv)
        env.reset(seed=0, options={"start": [0, 0, 0.025]})
        _, _, _, _, info = env.step(np.array([0, 0, 0, 0, 0.5], np.float32))
        forces.append(info["force"])
    np.testing.assert_allclose(forces[1], 2 * forces[0], rtol=1e-3)  # positions differ by a hair


def test_single_and_batched_info_come_from_one_key_list() -> None:
    from eddy_gym.envs.simulation import INFO_KEYS

    env = eddy_gym.EddySphereEnv()
    _, info = env.reset(seed=1)
    _, _, _, _, info = env.step(np.full(5, 0.2, np.float32))
    batch = env.sim.batch_info()
    assert tuple(info) == INFO_KEYS == tuple(batch)
    for key in INFO_KEYS:
        if key == "plant":  # a dict of floats, batched: a dict of arrays (N,)
            assert info[key] == {k: v[0] for k, v in batch[key].items()}
            continue
        np.testing.assert_array_equal(np.asarray(info[key]), batch[key][0], err_msg=key)
    vec = gym.make_vec("EddySphere-5coil-v0", num_envs=2, vectorization_mode="vector_entry_point")
    _, vinfo = vec.reset(seed=0)
    assert set(INFO_KEYS) <= set(vinfo) and vinfo["camera_measurement"].shape == (2, 3)


def test_stepping_a_terminated_env_is_an_error() -> None:
    env = eddy_gym.EddySphereEnv()
    env.reset(seed=0)
    terminated = False
    for _ in range(400):
        _, _, terminated, _, _ = env.step(np.zeros(5, np.float32))
        if terminated:
            break
    assert terminated
    with pytest.raises(RuntimeError, match="terminated"):
        env.step(np.zeros(5, np.float32))
    env.reset(seed=1)
    env.step(np.zeros(5, np.float32))  # a reset makes it usable again


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"weight": float("nan")}, "'weight' must be a finite weight"),
        ({"weight": float("inf")}, "'weight' must be a finite weight"),
        ({"weight": "heavy"}, "'weight' must be a finite weight"),
        ({"start": [0, 0, float("nan")]}, "'start' must be a finite 3-vector"),
        ({"start": "centre"}, "'start' must be a finite 3-vector"),
        ({"currents": {"coil": 1}}, "'currents' must be 5 finite values"),
        ({"currents": [0, 0, 0, 0, float("nan")]}, "'currents' must be 5 finite values"),
        ({"trajectory": "spiral"}, "unknown trajectory 'spiral'"),
        ({"mass": 1.0}, r"unknown reset options \['mass'\]"),
    ],
)
def test_bad_reset_options_are_refused(options: dict, message: str) -> None:
    env = eddy_gym.EddySphereEnv()
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)


def test_a_non_finite_plant_state_is_lost_not_silent() -> None:
    env = eddy_gym.EddySphereEnv()
    env.reset(seed=0)
    env.sim.vel[0] = [np.nan, 0.0, 0.0]  # what a blown-up integration leaves
    obs, reward, terminated, truncated, info = env.step(np.zeros(5, np.float32))
    assert terminated and not truncated and info["lost"]
    assert np.isfinite(reward) and reward < -100.0 and np.isfinite(obs).all()


def test_importing_the_physics_does_not_build_the_envs() -> None:
    code = (
        "import sys, eddy_gym.physics, eddy_gym.calibration; "
        "print(sorted(m for m in ('numba', 'eddy_gym.envs.simulation', 'eddy_gym.envs.eddy_sphere', 'matplotlib') "
        "if m in sys.modules)); "
        "import gymnasium as gym; print('EddySphere-5coil-v0' in gym.registry)"
    )
    assert python_output(code).split() == ["[]", "True"]
