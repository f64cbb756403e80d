"""Privileged information: ``info["plant"]``, the ``privileged`` observation, and the ``observer_gain`` fields."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import eddy_gym
from eddy_gym.envs.plant_info import PLANT_FIELDS, PLANT_KEYS
from eddy_gym.observation import ObservationLayout
from eddy_gym.policy import EnvSpec, check_spec

FIXED = {
    "force_scale": 1.3, "weight_N": 6.1e-5, "drag_scale": 1.2, "lag_s": 0.07, "latency_s": 2 / 30,
    "slew_A_per_s": 800.0, "pixel_std_px": 0.7,
}  # fmt: skip
HOLD = {"trajectory": "hold", "trajectory_kwargs": {"duration": 6.0, "settle": 2.0}}


def test_info_plant_reports_the_parameters_the_trial_was_given() -> None:
    env = gym.make("EddySphere-5coil-v0", plant_set=FIXED, **HOLD)
    _, info = env.reset(seed=0)
    plant = info["plant"]
    assert tuple(plant) == PLANT_KEYS and all(isinstance(v, float) for v in plant.values())
    for key, value in FIXED.items():
        assert plant[key] == pytest.approx(value, rel=1e-12), key
    assert plant["force_gain"] == pytest.approx(1.3, rel=1e-12)  # the nominal sphere: gain = the set multiplier
    # the nominal plant without randomization: the calibration as the controller knows it, the default sample
    assert plant["calibration_error"] == 0.0 and plant["radius_m"] == pytest.approx(0.010)
    assert plant["weight_ramp_N_per_s"] == plant["bias_std_px"] == plant["burst_p"] == 0.0
    for _ in range(5):
        *_, info = env.step(env.action_space.sample())
    assert info["plant"] == plant  # constant over the episode
    info["plant"]["force_scale"] = 99.0  # a copy: the next step's info is not changed by it
    *_, later = env.step(env.action_space.sample())
    assert later["plant"]["force_scale"] == pytest.approx(1.3)


def test_batched_plant_info_is_each_trials_single_env_info() -> None:
    vec = gym.make_vec(
        "EddySphere-5coil-v0", num_envs=3, vectorization_mode="vector_entry_point", randomize="wide", **HOLD
    )
    _, vinfo = vec.reset(seed=[11, 12, 13])
    assert set(vinfo["plant"]) == set(PLANT_KEYS) and vinfo["plant"]["force_scale"].shape == (3,)
    fixed = gym.make_vec("EddySphere-5coil-v0", num_envs=3, vectorization_mode="vector_entry_point", randomize="wide",
                         plant_set={"force_scale": 1.3}, **HOLD)  # fmt: skip
    _, finfo = fixed.reset(seed=[11, 12, 13])
    np.testing.assert_allclose(finfo["plant"]["force_scale"], 1.3, rtol=1e-12)  # the set multiplier, as named
    alpha_ratio = finfo["plant"]["force_gain"] / finfo["plant"]["force_scale"]  # the drawn radii's polarisability
    assert len(set(alpha_ratio.round(6))) == 3 and np.all(np.abs(alpha_ratio - 1) < 0.6)
    assert len(set(vinfo["plant"]["force_scale"].round(9))) == 3  # three trials, three draws
    for i, seed in enumerate((11, 12, 13)):
        single = gym.make("EddySphere-5coil-v0", randomize="wide", **HOLD)
        _, info = single.reset(seed=seed)
        for key in PLANT_KEYS:
            assert vinfo["plant"][key][i] == pytest.approx(info["plant"][key], rel=1e-12, abs=0), key


def test_calibration_error_is_the_relative_size_of_the_sources_moment_error() -> None:
    from eddy_gym.envs.simulation import EddySimulation

    sim = EddySimulation(n_envs=4, plant="rig", **HOLD)
    sim.reset(np.ones(4, bool), [np.random.default_rng(s) for s in range(4)])
    truth = np.vstack([sim.system.source_moments, np.zeros((1, 3))])  # and the near-field source, 0 in the calibration
    expected = [np.linalg.norm(m - truth) / np.linalg.norm(truth) for m in sim.episode["src_mom"]]
    got = sim.batch_info()["plant"]["calibration_error"]
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert np.all(got > 0.01)  # the rig plant's calibration is off in every trial


def test_the_privileged_observation_carries_the_plant_normalised_through_autoresets() -> None:
    vec = gym.make_vec(
        "EddySphere-5coil-v0", num_envs=2, vectorization_mode="vector_entry_point", randomize="wide",
        privileged=True, trajectory="hold", trajectory_kwargs={"duration": 0.5, "settle": 0.1},
    )  # fmt: skip
    layout, sim = vec.unwrapped.layout, vec.unwrapped.sim
    core = ObservationLayout.of(vec.unwrapped.system)
    assert layout.size == core.size + len(PLANT_FIELDS) and vec.single_observation_space.shape == (layout.size,)
    obs, info = vec.reset(seed=[1, 2])
    seen = set()
    for step in range(40):  # 15 updates per episode: two autoresets per trial
        decoded = layout.decode(obs)
        # against the episode records themselves, not the table the info and observation share
        np.testing.assert_allclose(decoded["plant_lag_s"][:, 0], sim.episode["lag"], rtol=1e-6, err_msg=f"{step}")
        np.testing.assert_allclose(decoded["plant_radius_m"][:, 0], sim.episode["radius"], rtol=1e-6)
        for key in ("force_scale", "force_gain", "calibration_error", "weight_N"):
            np.testing.assert_allclose(
                decoded[f"plant_{key}"][:, 0], info["plant"][key], rtol=1e-6, err_msg=f"{step} {key}"
            )
        seen.update(np.round(sim.episode["lag"], 12).tolist())
        obs, _, _, _, info = vec.step(np.zeros((2, 5), np.float32))
    assert len(seen) == 6  # 2 trials x 3 episodes, each with its own draw: the fields follow the autoresets
    plain = gym.make(
        "EddySphere-5coil-v0", randomize="wide", trajectory="hold", trajectory_kwargs={"duration": 0.5, "settle": 0.1}
    )
    same = gym.make("EddySphere-5coil-v0", randomize="wide", privileged=True, trajectory="hold",
                    trajectory_kwargs={"duration": 0.5, "settle": 0.1})  # fmt: skip
    a, _ = plain.reset(seed=5)
    b, _ = same.reset(seed=5)
    np.testing.assert_array_equal(a, b[: core.size])  # the core fields are untouched
    with pytest.raises(ValueError, match="privileged must be true or false, got 'yes'"):
        gym.make("EddySphere-5coil-v0", privileged="yes")


def test_a_policy_that_needs_privileged_input_is_refused_where_there_is_none() -> None:
    system = eddy_gym.load_system("5coil")
    env = gym.make("EddySphere-5coil-v0", privileged=True)

    class Teacher:
        spec = EnvSpec.of(env)

    core = EnvSpec.from_parts(system.name, ObservationLayout.of(system), 30.0)
    with pytest.raises(ValueError, match=r"takes privileged input .*plant_force_scale.* never on a rig") as err:
        check_spec(Teacher(), core, "the policy")
    assert len(str(err.value).splitlines()) == 1
    check_spec(Teacher(), EnvSpec.of(env))  # on the simulated env that gives it, it runs


def test_observer_gain_fields_are_the_force_scale_observers_own_estimate() -> None:
    pytest.importorskip("stable_baselines3")
    from agents.action_levels import ObservationOptions, ResidualAction
    from baselines import PidSqpPolicy

    kwargs = {"plant_set": {"force_scale": 1.6}, **HOLD}
    wrapped = ResidualAction(gym.make("EddySphere-5coil-v0", **kwargs), observer="force-scale", strategy="min-power",
                             observer_gain=True, ekf_estimate=True)  # fmt: skip
    env = gym.make("EddySphere-5coil-v0", **kwargs)
    baseline = PidSqpPolicy("5coil", "min-power", trajectory="hold", observer="force-scale")
    agent_obs, _ = wrapped.reset(seed=4)
    obs, _ = env.reset(seed=4)
    stds = []
    for k in range(120):
        action, _ = baseline.predict(obs[None], episode_start=np.array([k == 0]))
        decoded = wrapped.layout.decode(agent_obs[None])
        assert decoded["est_force_scale"][0, 0] == pytest.approx(baseline.force_scale_estimate()[0], rel=1e-6)
        assert decoded["est_force_scale_std"][0, 0] == pytest.approx(baseline.force_scale_std()[0], rel=1e-6)
        stds.append(baseline.force_scale_std()[0])
        agent_obs, *_ = wrapped.step(np.zeros(3, np.float32))  # a zero residual: the baseline itself
        obs, *_ = env.step(action[0])
    assert stds[-1] < 0.5 * stds[0]  # the observer learns the gain: its uncertainty falls from the prior
    with pytest.raises(ValueError, match="observer_gain reads the force-scale observer's gain estimate"):
        ResidualAction(gym.make("EddySphere-5coil-v0"), observer_gain=True)
    with pytest.raises(ValueError, match="observer_gain must be true or false"):
        ObservationOptions(observer_gain=1)


def test_a_privileged_level_needs_a_privileged_env_and_the_other_way_round() -> None:
    pytest.importorskip("stable_baselines3")
    from agents.action_levels import ResidualAction

    with pytest.raises(ValueError, match="make the env with privileged=True"):
        ResidualAction(gym.make("EddySphere-5coil-v0"), privileged=True)
    with pytest.raises(ValueError, match="set the level's privileged option"):
        ResidualAction(gym.make("EddySphere-5coil-v0", privileged=True))
    level_env = ResidualAction(
        gym.make("EddySphere-5coil-v0", privileged=True, randomize="wide", **HOLD), privileged=True
    )
    obs, info = level_env.reset(seed=3)
    decoded = level_env.layout.decode(obs[None])
    assert decoded["plant_force_scale"][0, 0] == pytest.approx(info["plant"]["force_scale"], rel=1e-6)
    assert decoded["force_request"].shape == (1, 3)  # the level's own fields come after the plant's
