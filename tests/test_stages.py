"""The compiled stages of one control update, each against its numpy reference."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

import eddy_gym
from eddy_gym.envs import stages
from eddy_gym.envs.simulation import EddySimulation, RewardWeights
from eddy_gym.observation import MeasurementTracker
from eddy_gym.plant.actuators import coil_targets, cross_coupling
from eddy_gym.sensing.cameras import CameraNoise, simulate_detections, triangulate
from eddy_gym.tasks.metrics import switch_flags


@pytest.fixture()
def sim() -> EddySimulation:
    s = EddySimulation("5coil", n_envs=4, randomize=True)
    s.reset(np.ones(4, bool), [np.random.default_rng(k) for k in range(4)])
    return s


def test_detections_equal_the_numpy_simulator_and_triangulation(sim: EddySimulation) -> None:
    rng = np.random.default_rng(0)
    ep = sim.episode
    ep["outlier"][:] = 0.2  # exercise every branch: outliers and dropouts
    ep["dropout"][:] = 0.2
    out = np.empty(3)
    c = len(sim.cameras)
    checked = dropped = 0
    for _ in range(200):
        e = int(rng.integers(4))
        sim.pos[e] = sim.system.workspace_center + rng.uniform(-0.015, 0.015, 3)
        u = rng.random(stages.n_uniforms(c))
        ok = stages.detect(e, sim.plant, sim.episode, sim.sensors, sim.const, u, out)
        per = u[: 4 * c].reshape(c, 4)
        r = np.sqrt(-2 * np.log(per[:, 2]))
        normals = np.stack([r * np.cos(2 * np.pi * per[:, 3]), r * np.sin(2 * np.pi * per[:, 3])], axis=-1)
        px, seen = simulate_detections(
            sim.cam.projections, sim.cam.sizes, sim.pos[e : e + 1], ep["pixel_std"][e : e + 1],
            ep["dropout"][e : e + 1], ep["outlier"][e : e + 1], ep["outlier_std"][e : e + 1],
            per[None, :, :2], normals[None],
        )  # fmt: skip
        ref, ref_ok = triangulate(sim.cam.projections, px, seen)
        assert ok == bool(ref_ok[0])
        if ok:
            np.testing.assert_allclose(out, ref[0], rtol=1e-9, atol=1e-12)
            checked += 1
        else:
            assert np.isnan(out).all()
            dropped += 1
    assert checked > 100 and dropped > 0


@pytest.mark.parametrize("latency_frames", [0, 1, 3])
def test_the_delay_line_delivers_the_frame_captured_latency_updates_ago(latency_frames: int) -> None:
    sim = EddySimulation(
        "5coil", camera_noise=CameraNoise(pixel_std=0.0, dropout=0.0, outlier=0.0, latency_frames=latency_frames)
    )
    rng = [np.random.default_rng(1)]
    sim.reset(np.ones(1, bool), rng, options={"currents": [0, 0, 0, 0, 60.0]})
    history = [sim.pos[0].copy()] * (latency_frames + 1)  # at reset every buffered frame saw the start
    for _ in range(30):
        sim.step(np.array([[0.1, -0.1, 0.0, 0.2, 0.6]]), rng)
        history.append(sim.pos[0].copy())
        np.testing.assert_allclose(sim.sensors["delivered"][0], history[-1 - latency_frames], atol=1e-12)


def test_the_delay_stage_equals_a_queue() -> None:
    sim = EddySimulation("5coil", camera_noise=CameraNoise(latency_frames=2))
    sim.reset(np.ones(1, bool), [np.random.default_rng(0)])
    rng = np.random.default_rng(2)
    queue: deque[np.ndarray | None] = deque([sim.sensors["meas_buf"][0, 0].copy()] * 3, maxlen=3)
    for _ in range(50):
        ok = bool(rng.uniform() > 0.3)
        meas = rng.uniform(-1, 1, 3) if ok else np.full(3, np.nan)
        got = stages.delay(0, sim.sensors, sim.episode, meas, ok)
        queue.appendleft(meas if ok else None)
        expected = queue[2]
        assert got == (expected is not None)
        if expected is None:
            assert np.isnan(sim.sensors["delivered"][0]).all()
        else:
            np.testing.assert_array_equal(sim.sensors["delivered"][0], expected)


def test_the_tracker_stage_equals_the_measurement_tracker() -> None:
    sim = EddySimulation("5coil", camera_noise=CameraNoise(dropout=0.3, latency_frames=2))
    sim.reset(np.ones(1, bool), [np.random.default_rng(4)])
    s = sim.sensors
    ref = MeasurementTracker(1)
    ref.reset(np.array([True]), s["last"][0].copy(), bool(s["fresh"][0]))
    fresh_seen = stale_seen = 0
    for _ in range(60):
        sim.step(np.array([[0.2, 0, 0, 0, 0.5]]), [np.random.default_rng(4)])
        delivered = s["delivered"][0]
        ref.update(sim.t[0], delivered[None], np.isfinite(delivered).all(keepdims=True))
        np.testing.assert_array_equal(s["last"][0], ref.last[0])
        np.testing.assert_allclose(s["vel"][0], ref.vel[0], rtol=1e-12, atol=1e-15)
        assert s["age"][0] == pytest.approx(ref.age[0]) and s["fresh"][0] == ref.fresh[0]
        fresh_seen += bool(ref.fresh[0])
        stale_seen += not ref.fresh[0]
    assert fresh_seen > 10 and stale_seen > 5


def test_the_switch_stage_equals_the_offline_detector(sim: EddySimulation) -> None:
    rng = np.random.default_rng(5)
    steps = 200
    cmd = np.cumsum(rng.normal(0, 15, (steps, 5)), axis=0).clip(-100, 100)
    expected = switch_flags(cmd, sim.dt, sim.limit).any(axis=1)
    sim.book["switch_hist"][1] = 0.0
    sim.book["switch_count"][1] = 0
    got = np.array([stages.detect_switch(1, sim.book, cmd[k], 0.4 * sim.limit) for k in range(steps)])
    np.testing.assert_array_equal(got, expected)
    assert expected.sum() > 5


def test_the_reward_stage_equals_the_numpy_reward(sim: EddySimulation) -> None:
    rng = np.random.default_rng(6)
    w = sim.reward_weights
    for _ in range(50):
        e = int(rng.integers(4))
        sim.pos[e] = sim.system.workspace_center + rng.normal(0, 0.004, 3)
        sim.k[e] = int(rng.integers(0, sim.max_steps))
        ref = sim.system.workspace_center + rng.normal(0, 0.004, 3)
        cmd, prev = rng.uniform(-100, 100, 5), rng.uniform(-100, 100, 5)
        lost = bool(rng.uniform() < 0.3)
        got = stages.score(e, sim.plant, ref, cmd, prev, lost, sim.const)
        want = w.reward(
            np.array([np.linalg.norm(sim.pos[e] - ref)]), cmd[None], prev[None], np.array([lost]),
            np.array([sim.max_steps - sim.k[e]]), sim.limit,
        )[0]  # fmt: skip
        assert got == pytest.approx(want, rel=1e-12)


def test_reward_weights_change_the_numpy_and_compiled_reward_alike() -> None:
    w = RewardWeights(tracking=2.0, power=0.5, current_change=0.25)
    sim = EddySimulation("5coil", reward=w)
    sim.reset(np.ones(1, bool), [np.random.default_rng(0)])
    cmd, prev = np.full(5, 50.0), np.zeros(5)
    got = stages.score(0, sim.plant, sim.pos[0] + [0, 0, 0.002], cmd, prev, False, sim.const)
    assert got == pytest.approx(-2.0 * 2.0 - 0.5 * 0.25 - 0.25 * 0.25)


def test_the_lost_check_flags_faces_walls_and_non_finite_states(sim: EddySimulation) -> None:
    centre = sim.system.workspace_center
    radius = sim.radius[2]
    sim.plant["contact"][2] = False
    sim.pos[2], sim.vel[2] = centre, 0.0
    assert not stages.check_lost(2, sim.plant, sim.episode, sim.const)
    sim.pos[2] = centre + [0, 0, 0.025 - radius + 1e-6]  # within one radius of the surface
    assert stages.check_lost(2, sim.plant, sim.episode, sim.const)
    sim.pos[2] = centre
    sim.vel[2] = [np.nan, 0, 0]
    assert stages.check_lost(2, sim.plant, sim.episode, sim.const)
    sim.vel[2] = 0.0
    sim.plant["contact"][2] = True
    assert stages.check_lost(2, sim.plant, sim.episode, sim.const)


def test_coil_targets_equal_the_numpy_coupling_rule(sim: EddySimulation, rng: np.random.Generator) -> None:
    sim.episode["coupling"][0] = cross_coupling(5, 0.05)
    sim.const["identity_coupling"] = False
    for _ in range(20):
        cmd = rng.uniform(-100, 100, 5)
        stages.mix_targets(0, sim.plant, sim.episode, cmd, sim.const)
        np.testing.assert_allclose(sim.plant["target"][0], coil_targets(cmd, sim.episode["coupling"][0], 100.0))


def test_one_driver_step_moves_only_the_active_trials(sim: EddySimulation) -> None:
    before = sim.plant.copy()
    active = np.array([True, False, True, False])
    res = sim.step(np.full((4, 5), 0.3), [np.random.default_rng(k) for k in range(4)], active=active)
    assert np.all(sim.k[active] == before["k"][active] + 1) and np.all(sim.k[~active] == before["k"][~active])
    np.testing.assert_array_equal(sim.pos[~active], before["pos"][~active])
    assert np.all(res.reward[~active] == 0.0) and np.all(res.reward[active] < 0.0)
    assert res.obs.shape == (4, sim.layout.size) and np.isfinite(res.obs).all()


def test_bundled_four_coil_runs_the_same_stages() -> None:
    sim = EddySimulation(eddy_gym.load_system("4coil"), n_envs=2)
    sim.reset(np.ones(2, bool), [np.random.default_rng(0), np.random.default_rng(1)])
    res = sim.step(np.zeros((2, 4)), [np.random.default_rng(0), np.random.default_rng(1)])
    assert res.obs.shape == (2, 22) and np.isfinite(res.obs).all()


@pytest.mark.parametrize("latency_frames", [1, 3])
def test_measurement_latency_is_the_age_since_capture(latency_frames: int) -> None:
    env = eddy_gym.EddySphereEnv(camera_noise=CameraNoise(dropout=0.3, latency_frames=latency_frames))
    env.reset(seed=2)
    dt = 1 / 30
    for _ in range(60):
        _, _, _, _, info = env.step(np.array([0.2, 0, 0, 0, 0.5], np.float32))
        fresh = np.isfinite(info["camera_measurement"]).all()
        if fresh:
            assert info["measurement_latency"] == pytest.approx(latency_frames * dt)
        else:
            assert info["measurement_latency"] > latency_frames * dt


def test_a_start_no_camera_saw_begins_where_the_sample_was_put_not_at_its_true_position() -> None:
    env = eddy_gym.EddySphereEnv(camera_noise=CameraNoise(dropout=1.0))
    obs, info = env.reset(seed=3)
    start = env.trajectory.start
    assert not np.allclose(info["position"], start, atol=1e-4)  # the true start is a few mm off
    np.testing.assert_array_equal(info["measurement"], start)
    assert np.isnan(info["camera_measurement"]).all()


@pytest.mark.parametrize("horizon", [100.0, 7.0, math.inf])
def test_a_loss_charges_the_error_cap_for_at_most_the_loss_horizon(horizon: float) -> None:
    sim = EddySimulation("5coil", reward={"loss_horizon": horizon})
    sim.reset(np.ones(1, bool), [np.random.default_rng(0)])
    cmd = np.zeros(5)
    for k, remaining in ((sim.max_steps - 3, 3), (10, sim.max_steps - 10)):
        sim.k[0] = k
        ref = sim.pos[0].copy()  # zero tracking error: the reward is the loss term alone
        got = stages.score(0, sim.plant, ref, cmd, cmd, True, sim.const)
        assert got == pytest.approx(-(100.0 + 10.0 * min(remaining, horizon)))
        want = sim.reward_weights.reward(
            np.zeros(1), cmd[None], cmd[None], np.ones(1, bool), np.array([remaining]), 100.0
        )
        assert got == pytest.approx(want[0])
    with pytest.raises(ValueError, match="loss_horizon must be >= 0"):
        RewardWeights(loss_horizon=-1.0)
    with pytest.raises(ValueError, match=r"unknown reward weights \['bonus'\]"):
        EddySimulation("5coil", reward={"bonus": 1.0})


def test_the_usual_latencies_share_one_record_layout() -> None:
    """Nominal (1 frame), randomized (up to 2 or 3) and rig (2-3) trials keep delay lines of one
    length, so the compiled stages compile once for all of them; a longer latency still fits."""
    layouts = {
        EddySimulation("5coil", randomize=r, plant=p).sensors.dtype
        for r, p in ((False, "nominal"), (True, "nominal"), ("wide", "nominal"), (False, "rig"))
    }
    assert len(layouts) == 1
    long = EddySimulation("5coil", camera_noise=CameraNoise(latency_frames=6))
    assert long.sensors["meas_buf"].shape[1] == 7


def _driver_run(plant: str, chunks: int | None, threads: int = 2) -> list[np.ndarray]:
    """40 trials for 150 updates under random actions (some trials held each update, lost trials
    reset) by the serial driver (``chunks`` None) or the parallel one; everything they wrote."""
    import numba

    n = 40
    sim = EddySimulation("5coil", n_envs=n, **({"plant": "rig"} if plant == "rig" else {"randomize": "wide"}))
    rngs = [np.random.default_rng(k) for k in range(n)]
    sim.reset(np.ones(n, bool), rngs)
    rng = np.random.default_rng(9)
    out: list[np.ndarray] = []
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        for _ in range(150):
            run = rng.random(n) > 0.2
            sim._blocks.refill(run, rngs)
            ref_pos, ref_vel = np.empty((n, 3)), np.empty((n, 3))
            args = (
                run, rng.uniform(-0.7, 0.7, (n, 5)), sim._blocks.block, sim._blocks.pos, *sim._ref_tables,
                sim.plant, sim.episode, sim.sensors, sim.book, sim.const, sim._obs, ref_pos, ref_vel,
            )  # fmt: skip
            used = stages.step(*args) if chunks is None else stages.step_parallel(*args, chunks)
            sim._blocks.used_up = used > 0
            out += [sim._obs.copy(), ref_pos, ref_vel, sim.plant.copy(), sim.sensors.copy(), sim.book.copy()]
            out.append(np.array([used]))
            ended = sim.book["terminated"] | sim.book["truncated"]
            if ended.any():
                sim.reset(ended, rngs)
    finally:
        numba.set_num_threads(before)
    return out


@pytest.mark.parametrize("plant", ["wide", "rig"])
def test_the_parallel_driver_equals_the_serial_one_to_the_last_bit(plant: str) -> None:
    """The trials share nothing, so splitting them into chunks on threads changes no number:
    observations, references, every state record and the used-up count, for 1-7 chunks."""
    serial = _driver_run(plant, None)
    assert any(r["lost"].any() for r in serial[3::7])  # losses and resets were exercised
    for chunks, threads in [(1, 1), (2, 2), (3, 2), (7, 1)]:
        parallel = _driver_run(plant, chunks, threads)
        assert len(parallel) == len(serial)
        for a, b in zip(serial, parallel, strict=True):
            for name in a.dtype.names or (None,):  # field by field: NaN equals NaN there
                np.testing.assert_array_equal(a if name is None else a[name], b if name is None else b[name])


def test_the_parallel_driver_refuses_a_non_finite_action_and_changes_nothing() -> None:
    n = 8
    sim = EddySimulation("5coil", n_envs=n)
    rngs = [np.random.default_rng(k) for k in range(n)]
    sim.reset(np.ones(n, bool), rngs)
    sim._blocks.refill(None, rngs)
    actions = np.zeros((n, 5))
    actions[5, 3] = np.nan
    before = [sim.plant.copy(), sim.sensors.copy(), sim.book.copy(), sim._blocks.pos.copy(), sim._obs.copy()]
    ref_pos, ref_vel = np.empty((n, 3)), np.empty((n, 3))
    got = stages.step_parallel(
        np.ones(n, bool), actions, sim._blocks.block, sim._blocks.pos, *sim._ref_tables, sim.plant, sim.episode,
        sim.sensors, sim.book, sim.const, sim._obs, ref_pos, ref_vel, 2,
    )  # fmt: skip
    assert got == -1 - (5 * 5 + 3)
    after = [sim.plant, sim.sensors, sim.book, sim._blocks.pos, sim._obs]
    for a, b in zip(before, after, strict=True):
        for name in a.dtype.names or (None,):
            np.testing.assert_array_equal(a if name is None else a[name], b if name is None else b[name])
