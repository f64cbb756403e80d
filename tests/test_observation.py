"""The shared observation builder and measurement tracker."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import eddy_gym
from baselines import PidSqpPolicy
from eddy_gym.observation import MeasurementTracker, ObservationLayout, Observer
from eddy_gym.plant.randomization import DomainRandomization
from eddy_gym.sensing.cameras import CameraNoise


@pytest.fixture()
def layout() -> ObservationLayout:
    s = eddy_gym.load_system("5coil")
    return ObservationLayout(s.n_coils, s.workspace_center, s.current_limit)


def test_layout_names_contiguous_slices(layout: ObservationLayout) -> None:
    names = [f[0] for f in layout.fields]
    assert names == [
        "meas_pos",
        "meas_vel",
        "pos_error",
        "ref_pos",
        "ref_vel",
        "currents",
        "meas_age",
        "meas_fresh",
        "time",
    ]
    stops = [sl.stop for sl in layout.slices.values()]
    starts = [sl.start for sl in layout.slices.values()]
    assert starts[0] == 0 and starts[1:] == stops[:-1] and stops[-1] == layout.size == 23
    assert layout.space().shape == (23,)


@pytest.mark.parametrize("system", ["5coil", "4coil"])
@pytest.mark.parametrize("extras", [(), (("force_request", 3, 1e-4), ("estimate", 6, 0.01))])
def test_build_then_decode_returns_every_si_input(system: str, extras: tuple, rng: np.random.Generator) -> None:
    s = eddy_gym.load_system(system)
    layout = ObservationLayout(s.n_coils, s.workspace_center, s.current_limit).with_extras(extras)
    nc, n = s.n_coils, 6
    meas = layout.centre + rng.uniform(-0.02, 0.02, (n, 3))
    ref = layout.centre + rng.uniform(-0.02, 0.02, (n, 3))
    vel, rvel = rng.uniform(-0.01, 0.01, (n, 3)), rng.uniform(-0.003, 0.003, (n, 3))
    cur = rng.uniform(-100, 100, (n, nc))
    age, fresh, t = rng.uniform(0, 1, n), rng.uniform(size=n) > 0.5, rng.uniform(0, 100, n)
    extra_values = {name: rng.uniform(-0.5, 0.5, (n, size)) * scale for name, size, scale in extras}
    obs = layout.build(meas, vel, ref, rvel, cur, age, fresh, t, extra_values)
    assert obs.dtype == np.float32 and obs.shape == (n, 18 + nc + sum(e[1] for e in extras))
    d = layout.decode(obs)
    expected = {
        "meas_pos": meas, "meas_vel": vel, "ref_pos": ref, "ref_vel": rvel, "pos_error": ref - meas,
        "currents": cur, "meas_age": age, "meas_fresh": fresh.astype(float), "time": t, **extra_values,
    }  # fmt: skip
    assert set(d) == set(expected)  # every field is decoded, none skipped
    for name, value in expected.items():
        scale = dict((f[0], f[2]) for f in layout.fields)[name]
        np.testing.assert_allclose(d[name], value, rtol=1e-6, atol=2e-7 * scale * 10, err_msg=name)


def test_the_compiled_fill_reads_its_offsets_from_the_layout() -> None:
    """Core fields land where the layout's slices say, with or without extra fields after them."""
    s = eddy_gym.load_system("5coil")
    plain = ObservationLayout(s.n_coils, s.workspace_center, s.current_limit)
    wide = plain.with_extras([("force_request", 3, 1e-4)])
    args = (
        np.array([[0.001, 0.002, 0.03]]), np.array([[0.001, 0, 0]]), np.array([[0, 0, 0.025]]),
        np.array([[0, 0.002, 0]]), np.array([[10.0, 20, 30, 40, 50]]), np.array([0.1]), np.array([True]),
        np.array([12.0]),
    )  # fmt: skip
    a, b = plain.build(*args), wide.build(*args, {"force_request": [[1e-5, 0, -1e-5]]})
    np.testing.assert_array_equal(b[0, : plain.size], a[0])
    np.testing.assert_allclose(b[0, wide.slices["force_request"]], [0.1, 0, -0.1], rtol=1e-6)
    for name in ("meas_pos", "currents", "time"):
        np.testing.assert_array_equal(plain.core_offsets[list(plain.slices).index(name)], plain.slices[name].start)
    with pytest.raises(ValueError, match="unknown extra observation field 'nope'"):
        wide.build(*args, {"nope": [[0.0]]})
    with pytest.raises(ValueError, match="names must be unique"):
        plain.with_extras([("time", 1, 1.0)])


def test_build_clips_to_the_space(layout: ObservationLayout) -> None:
    far = np.array([[1.0, 0.0, 0.0]])
    obs = layout.build(
        far,
        np.zeros((1, 3)),
        far,
        np.zeros((1, 3)),
        np.zeros((1, 5)),
        np.array([50.0]),
        np.array([False]),
        np.array([0.0]),
    )
    assert obs.max() == 10.0 and layout.space().contains(obs[0])


def test_tracker_velocity_age_and_dropouts() -> None:
    tr = MeasurementTracker(1)
    tr.reset(np.array([True]), np.array([0.0, 0.0, 0.02]))
    tr.update(0.1, np.array([[0.001, 0.0, 0.02]]), np.array([True]))
    np.testing.assert_allclose(tr.vel[0], [0.01, 0, 0])
    fresh = tr.update(0.2, np.array([[np.nan, np.nan, np.nan]]), np.array([False]))
    assert not fresh[0] and tr.age[0] == pytest.approx(0.1)
    np.testing.assert_allclose(tr.last[0], [0.001, 0.0, 0.02])
    tr.update(0.3, np.array([[0.003, 0.0, 0.02]]), np.array([True]))
    np.testing.assert_allclose(tr.vel[0], [0.01, 0, 0])  # over the 0.2 s since the last valid one
    assert tr.age[0] == 0.0


def rebuild_with_observer(env_obs: list, infos: list, layout: ObservationLayout, first_position) -> None:
    """Feed an Observer what the bridge would have and compare with every env observation."""
    obs = Observer(layout)
    obs.reset(0.0, first_position)
    for k, info in enumerate(infos):
        got = obs.observe(
            info["time"], info["camera_measurement"], info["reference"], info["reference_velocity"],
            info["currents_commanded"], measured_at=info["measurement_time"],
        )  # fmt: skip
        np.testing.assert_array_equal(got, env_obs[k], err_msg=f"update {k + 1}")


@pytest.mark.parametrize("randomize", [False, True])
def test_the_observer_rebuilds_every_single_env_observation(randomize: bool) -> None:
    noise = CameraNoise(dropout=0.3, outlier=0.05, latency_frames=1)
    dr = DomainRandomization(dropout=(0.2, 0.4), outlier=(0.02, 0.05), latency_frames=(1, 3))
    env = gym.make("EddySphere-5coil-v0", camera_noise=noise, randomize=dr if randomize else False)
    layout = env.unwrapped.layout
    policy = PidSqpPolicy("5coil", "min-delta")  # keeps the sample in the water, so episodes run long
    misses = 0
    for seed in range(3):
        first, info0 = env.reset(seed=seed)
        observations, infos = [], []
        o = first
        for k in range(200):
            action, _ = policy.predict(o, episode_start=k == 0)
            o, _, terminated, truncated, info = env.step(action)
            observations.append(o)
            infos.append(info)
            misses += int(np.isnan(info["camera_measurement"]).any())
            if terminated or truncated:
                break
        rebuild_with_observer(observations, infos, layout, info0["measurement"])
    assert misses > 20  # frames with no position (dropouts) were exercised


def test_the_observer_starts_from_the_decoded_first_observation() -> None:
    """From the first observation's decoded position (float32-rounded), the rebuild agrees to float32 precision."""
    env = gym.make("EddySphere-5coil-v0")
    layout = env.unwrapped.layout
    first, _ = env.reset(seed=3)
    obs = Observer(layout)
    obs.reset(0.0, layout.decode(first)["meas_pos"])
    for _ in range(60):
        o, _, _, _, info = env.step(np.array([0, 0, 0, 0, 0.6], np.float32))
        got = obs.observe(
            info["time"], info["camera_measurement"], info["reference"], info["reference_velocity"],
            info["currents_commanded"],
        )  # fmt: skip
        np.testing.assert_allclose(got, o, rtol=0, atol=2e-5)


@pytest.mark.parametrize("randomize", [False, True])
def test_the_observer_rebuilds_every_batched_observation_through_autoresets(randomize: bool) -> None:
    n = 4
    vec = gym.make_vec(
        "EddySphere-5coil-v0", num_envs=n, vectorization_mode="vector_entry_point",
        camera_noise=CameraNoise(dropout=0.15, outlier=0.05), randomize=randomize,
    )  # fmt: skip
    layout = vec.unwrapped.layout
    obs, info = vec.reset(seed=10)
    observers = [Observer(layout) for _ in range(n)]
    for i in range(n):
        observers[i].reset(0.0, info["measurement"][i])
    rng = np.random.default_rng(1)
    restarted = np.zeros(n, bool)
    resets = 0
    for _ in range(200):
        actions = rng.uniform(-0.4, 0.6, (n, 5)).astype(np.float32)
        actions[0] = 0.0  # trial 0 sinks and autoresets
        obs, _, terminated, truncated, info = vec.step(actions)
        for i in range(n):
            if restarted[i]:  # NEXT_STEP autoreset: this observation is the new episode's first
                observers[i].reset(0.0, info["measurement"][i])
                resets += 1
                continue
            got = observers[i].observe(
                info["time"][i], info["camera_measurement"][i], info["reference"][i],
                info["reference_velocity"][i], info["currents_commanded"][i],
                measured_at=info["measurement_time"][i],
            )  # fmt: skip
            np.testing.assert_array_equal(got, obs[i])
        restarted = terminated | truncated
    assert resets >= 1


def test_the_observer_refuses_use_before_reset_and_bad_positions() -> None:
    s = eddy_gym.load_system("5coil")
    obs = Observer(ObservationLayout(s.n_coils, s.workspace_center, s.current_limit))
    with pytest.raises(RuntimeError, match="reset"):
        obs.observe(0.0, [0, 0, 0.025], [0, 0, 0.025], [0, 0, 0], np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        obs.reset(0.0, [np.nan, 0, 0])


def test_measured_at_stamps_the_velocity_and_age_by_when_the_measurement_was_taken() -> None:
    """On a rig a fix stands for its frames' arrival, between two updates: the velocity is the change of
    position over the change of those times (not of the update times), the age the update time minus it."""
    s = eddy_gym.load_system("5coil")
    layout = ObservationLayout(s.n_coils, s.workspace_center, s.current_limit)
    ref, zero = np.array([0, 0, 0.025]), np.zeros(3)
    stamped, plain = Observer(layout), Observer(layout)
    for o in (stamped, plain):
        o.reset(0.0, ref)
    # the sample moves at 10 mm/s in x; frames arrive 10 ms and 2 ms before updates 1/30 s apart
    t1, t2 = 1 / 30, 2 / 30
    a1, a2 = t1 - 0.010, t2 - 0.002
    for t, at in ((t1, a1), (t2, a2)):
        meas = ref + [0.01 * at, 0, 0]
        stamped.observe(t, meas, ref, zero, np.zeros(5), measured_at=at)
        plain.observe(t, meas, ref, zero, np.zeros(5))
    assert stamped.measured_velocity[0] == pytest.approx(0.01, rel=1e-9)
    assert plain.measured_velocity[0] == pytest.approx(0.01 * (a2 - a1) / (t2 - t1), rel=1e-9)  # 24% high
    assert stamped.measurement_age == pytest.approx(0.002) and plain.measurement_age == 0.0
    assert stamped.measured_at == pytest.approx(a2)
    with pytest.raises(ValueError, match="measured_at"):
        stamped.observe(t2 + 0.01, ref, ref, zero, np.zeros(5), measured_at=t2 + 0.02)
