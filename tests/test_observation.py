"""The shared observation builder and measurement tracker."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from eddy_gym.observation import MeasurementTracker, ObservationLayout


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


def test_build_then_decode_returns_the_si_inputs(layout: ObservationLayout, rng: np.random.Generator) -> None:
    n = 6
    meas = layout.centre + rng.uniform(-0.02, 0.02, (n, 3))
    ref = layout.centre + rng.uniform(-0.02, 0.02, (n, 3))
    vel, rvel = rng.uniform(-0.01, 0.01, (n, 3)), rng.uniform(-0.003, 0.003, (n, 3))
    cur = rng.uniform(-100, 100, (n, 5))
    age, fresh, t = rng.uniform(0, 1, n), rng.uniform(size=n) > 0.5, rng.uniform(0, 100, n)
    obs = layout.build(meas, vel, ref, rvel, cur, age, fresh, t)
    assert obs.dtype == np.float32 and obs.shape == (n, 23)
    d = layout.decode(obs)
    for name, value in [
        ("meas_pos", meas),
        ("meas_vel", vel),
        ("ref_pos", ref),
        ("ref_vel", rvel),
        ("pos_error", ref - meas),
    ]:
        np.testing.assert_allclose(d[name], value, atol=1e-8)
    np.testing.assert_allclose(d["currents"], cur, rtol=1e-6)
    np.testing.assert_array_equal(d["meas_fresh"] == 1.0, fresh)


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


def test_env_tracking_equals_the_reference_tracker() -> None:
    """The compiled step keeps the same last/velocity/age as MeasurementTracker fed the delivered frames."""
    env = eddy_gym.EddySphereEnv("5coil", camera_noise=eddy_gym.sensors.CameraNoise(dropout=0.3, latency_frames=2))
    sim = env.sim
    env.reset(seed=4)
    ref = MeasurementTracker(1)
    ref.reset(np.array([True]), sim.tracker.last[0].copy(), bool(sim.tracker.fresh[0]))
    for _ in range(40):
        env.step(np.array([0.2, 0, 0, 0, 0.5], np.float32))
        lat = sim.latency[0]
        ref.update(sim.t[0], sim.meas_buf[0, lat][None], sim.valid_buf[0, lat][None])
        np.testing.assert_allclose(sim.tracker.last[0], ref.last[0], rtol=1e-12)
        np.testing.assert_allclose(sim.tracker.vel[0], ref.vel[0], rtol=1e-9, atol=1e-12)
        assert sim.tracker.age[0] == pytest.approx(ref.age[0]) and sim.tracker.fresh[0] == ref.fresh[0]
