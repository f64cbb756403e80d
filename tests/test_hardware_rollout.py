"""Rollouts through the emulator over real loopback sockets: rendered images, detection,
triangulation, the runner's hand-over, and every fail-safe stop.

Each test starts its own emulator (the plant runs from the first ``arm``) and stops it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import eddy_gym
from baselines import OpenLoopPolicy, PidSqpPolicy
from eddy_cli.policies import resolve_policy, start_currents
from eddy_gym.metrics import rmse_mm
from eddy_gym.policy import EnvSpec
from eddy_gym.sensors import load_cameras
from eddy_gym.telemetry import read_telemetry, telemetry_columns
from eddy_gym.trajectories import make_trajectory
from hardware_bridge.emulator import Emulator
from hardware_bridge.runner import RigSystem, RolloutConfig, RolloutResult
from hardware_bridge.session import run_rollout

SYSTEM = eddy_gym.load_system("5coil")
RIG = RigSystem.of(SYSTEM)
SPEC = EnvSpec.from_parts(SYSTEM.name, RIG.layout, 30.0)
HOLD = make_trajectory("hold", SYSTEM.workspace)


@pytest.fixture(scope="module")
def pid() -> PidSqpPolicy:
    return PidSqpPolicy(SYSTEM, strategy="min-delta", trajectory=HOLD)


@pytest.fixture(scope="module")
def hold_currents() -> tuple[float, ...]:
    return tuple(start_currents(SYSTEM, HOLD.start))


@pytest.fixture()
def emulator(tmp_path: Path):
    with Emulator(SYSTEM, trajectory=HOLD, seed=7) as emu:
        emu.write_camera_file(tmp_path / "cams.yaml")
        yield emu


def run(
    emu: Emulator,
    policy: Any,
    tmp_path: Path,
    hold: tuple[float, ...],
    duration: float = 3.0,
    spec: EnvSpec = SPEC,
    during: Any = None,
    stop_requested: Any = None,
    **config: Any,
) -> tuple[RolloutResult, Path]:
    cams = load_cameras(tmp_path / "cams.yaml")
    log = tmp_path / "run.csv"
    if during is not None:
        threading.Thread(target=during, daemon=True).start()
    result, _ = run_rollout(
        policy, spec, RIG, HOLD, emu.driver_url, cams, log,
        RolloutConfig(duration=duration, hold_currents=hold, **config), stop_requested,
    )  # fmt: skip
    return result, log


def test_baseline_holds_through_emulated_cameras_within_2_mm(emulator, pid, hold_currents, tmp_path) -> None:
    result, log = run(emulator, pid, tmp_path, hold_currents, duration=5.0)
    assert result.completed, result.reason
    header = log.read_text().splitlines()[0].split(",")
    rig_columns = [c for c in telemetry_columns(5) if not c.startswith("true_")]
    assert header[: len(rig_columns)] == rig_columns  # what evaluate's CSVs hold, minus the truth
    tel = read_telemetry(log)  # the evaluate tools read it
    policy_rows = tel["t"] >= 0
    assert policy_rows.sum() == pytest.approx(5.0 * 30, abs=3)
    rmse = rmse_mm(tel["t"], tel["meas"], tel["ref"], settle=0.0)
    assert rmse < 2.0, rmse
    truth = emulator.device.truth()
    assert np.linalg.norm(truth["position"] - HOLD.start) < 2e-3  # the true sphere is where the cameras say
    assert np.all(np.isfinite(tel["est"][policy_rows]))  # the baseline's EKF estimate is logged
    lat = tel["latency"][policy_rows]
    assert np.all((lat > 0) & (lat < 0.2))
    assert tel["t"][0] < 0  # the hold rows come first, before the hand-over
    assert result.stats["frame_to_command_s"]["median"] < 0.05
    assert "disarmed" in result.stats["safe_state"]
    assert truth["state"] == "disarmed" and emulator.device.counters.trips == 0


class _FailingPolicy:
    """Wraps a policy and returns NaN from the ``after``-th prediction on."""

    def __init__(self, inner: Any, after: int) -> None:
        self.inner, self.after, self.calls = inner, after, 0

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        self.calls += 1
        a, s = self.inner.predict(obs, state, episode_start, deterministic)
        return (np.full_like(a, np.nan) if self.calls > self.after else a), s

    def reset(self, mask: Any = None) -> None:
        self.inner.reset(mask)


def test_non_finite_policy_output_zeroes_and_disarms(emulator, pid, hold_currents, tmp_path) -> None:
    result, log = run(emulator, _FailingPolicy(pid, after=30), tmp_path, hold_currents, duration=5.0)
    assert result.exit_code == 1 and "policy returned" in result.reason and "\n" not in result.reason
    tel = read_telemetry(log)
    assert np.all(np.isfinite(tel["i_cmd"]))  # nothing non-finite was ever sent or logged as sent
    assert (tel["t"] >= 0).sum() >= 29  # the rows up to the fault are kept
    assert emulator.device.truth()["state"] == "disarmed"
    np.testing.assert_array_equal(emulator.device.commanded, 0.0)


def test_policy_built_for_another_system_is_refused_before_arming(emulator, pid, hold_currents, tmp_path) -> None:
    other = EnvSpec.from_parts("eddy-gym 4-coil", RigSystem.of(eddy_gym.load_system("4coil")).layout, 30.0)

    class Foreign:
        spec = other

        def predict(self, *a: Any, **k: Any):  # pragma: no cover - never reached
            raise AssertionError

        def reset(self, mask: Any = None) -> None:  # pragma: no cover
            pass

    result, _ = run(emulator, Foreign(), tmp_path, hold_currents)
    assert result.exit_code == 1 and "4-coil" in result.reason and "built for" in result.reason
    assert emulator.device.plant_started is None and emulator.device.counters.sets == 0  # never armed


class _Zero:
    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        return np.zeros(5, dtype=np.float32), None

    def reset(self, mask: Any = None) -> None:
        pass


def test_a_sinking_sample_is_lost_at_the_boundary(emulator, hold_currents, tmp_path) -> None:
    t0 = time.monotonic()
    result, log = run(emulator, _Zero(), tmp_path, hold_currents, duration=20.0)
    assert result.exit_code == 1 and "sample lost" in result.reason
    assert time.monotonic() - t0 < 8.0
    tel = read_telemetry(log)
    assert np.nanmin(tel["meas"][:, 2]) < 0.0115  # it was seen sinking toward the floor
    assert emulator.device.truth()["state"] == "disarmed"


def test_a_camera_that_stops_stops_the_run(emulator, pid, hold_currents, tmp_path) -> None:
    def kill_cameras() -> None:
        time.sleep(2.0)
        emulator.camera_server.stop()

    t0 = time.monotonic()
    result, _ = run(emulator, pid, tmp_path, hold_currents, duration=20.0, during=kill_cameras)
    assert result.exit_code == 1 and "camera" in result.reason
    assert time.monotonic() - t0 < 6.0
    assert emulator.device.truth()["state"] == "disarmed"


def test_stop_request_zeroes_and_disarms(emulator, pid, hold_currents, tmp_path) -> None:
    t0 = time.monotonic()
    result, _ = run(
        emulator,
        pid,
        tmp_path,
        hold_currents,
        duration=20.0,
        stop_requested=lambda: 2 if time.monotonic() - t0 > 2.0 else None,
    )
    assert result.exit_code == 130 and "signal 2" in result.reason
    assert emulator.device.truth()["state"] == "disarmed"


def test_dry_run_never_arms(emulator, pid, hold_currents, tmp_path) -> None:
    result, log = run(emulator, pid, tmp_path, hold_currents, duration=1.0, dry_run=True)
    assert result.completed and "dry run" in result.reason
    assert emulator.device.plant_started is None and emulator.device.counters.sets == 0
    tel = read_telemetry(log)
    assert (tel["t"] >= 0).sum() >= 29 and np.all(np.isfinite(tel["meas"][tel["t"] >= 0]))


def test_open_loop_and_a_trained_model_run_unchanged(emulator, hold_currents, tmp_path) -> None:
    result, _ = run(emulator, OpenLoopPolicy(SYSTEM, trajectory=HOLD), tmp_path, hold_currents, duration=2.0)
    assert result.completed, result.reason
    model = Path(__file__).resolve().parents[1] / "agents" / "models" / "ppo-residual-5coil-s0.zip"
    policy = resolve_policy(str(model), SYSTEM, trajectory="hold")  # what the CLI builds
    with Emulator(SYSTEM, trajectory=HOLD, seed=8) as fresh:  # the first run left the sample sinking
        fresh.write_camera_file(tmp_path / "cams.yaml")
        result, log = run(fresh, policy, tmp_path, hold_currents, duration=3.0)
    assert result.completed, result.reason
    tel = read_telemetry(log)
    assert rmse_mm(tel["t"], tel["meas"], tel["ref"], settle=0.0) < 2.0
