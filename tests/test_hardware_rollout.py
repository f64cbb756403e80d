"""Rollouts through the emulator over real loopback sockets: rendered images, detection,
triangulation, the runner's hand-over, and every fail-safe stop.

Each test starts its own emulator (the plant runs from the first ``arm``) and stops it.
"""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import eddy_gym
from baselines import OpenLoopPolicy, PidSqpPolicy
from eddy_cli.policies import resolve_policy, start_currents
from eddy_gym.evaluation.telemetry import read_telemetry, telemetry_columns
from eddy_gym.policy import EnvSpec
from eddy_gym.sensing.cameras import load_cameras
from eddy_gym.tasks.metrics import rmse_mm
from eddy_gym.tasks.trajectories import make_trajectory
from hardware_bridge.emulator import Emulator
from hardware_bridge.runner import RigSystem, RolloutConfig, RolloutResult
from hardware_bridge.session import detection_log_path, run_rollout
from tests.helpers import csv_columns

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
    trajectory: Any = HOLD,
    **config: Any,
) -> tuple[RolloutResult, Path]:
    cams = load_cameras(tmp_path / "cams.yaml")
    log = tmp_path / "run.csv"
    if during is not None:
        threading.Thread(target=during, daemon=True).start()
    result, _ = run_rollout(
        policy, spec, RIG, trajectory, emu.driver_url, cams, log,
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
    cols = csv_columns(log)
    policy_rows = cols["phase"] == 1
    assert np.array_equal(policy_rows, np.isfinite(cols["policy_t"]))
    assert policy_rows.sum() == pytest.approx(5.0 * 30, abs=8)  # 5 s at 30 Hz; a loaded machine may run a few over
    steps = np.diff(tel["t"])
    # the 30 Hz schedule keeps its deadlines (t0 + k / 30): a late update is followed by a short one,
    # so the median step and the mean rate hold where single steps jitter by several ms (a test
    # worker beside this one on a 2-core machine); running free or at another rate fails both
    assert np.all(steps > 0)
    assert abs(np.median(steps) - 1 / 30) < 0.003, np.median(steps)
    assert abs(np.mean(steps) - 1 / 30) < 0.1 / 30, np.mean(steps)
    rmse = rmse_mm(tel["t"][policy_rows], tel["meas"][policy_rows], tel["ref"][policy_rows], settle=0.0)
    assert rmse < 2.0, rmse
    truth = emulator.device.truth()
    assert np.linalg.norm(truth["position"] - HOLD.start) < 2e-3  # the true sphere is where the cameras say
    assert np.all(np.isfinite(tel["est"][policy_rows]))  # the baseline's EKF estimate is logged
    lat = tel["latency"][policy_rows]
    assert np.all((lat > 0) & (lat < 0.2))
    assert cols["phase"][0] == 0 and np.all(np.diff(cols["phase"]) >= 0)  # the open-loop hold comes first
    np.testing.assert_allclose(
        tel["i_cmd"][1 : np.argmax(policy_rows)], np.tile(hold_currents, (np.argmax(policy_rows) - 1, 1))
    )
    det = csv_columns(detection_log_path(log))  # every frame of every camera, also those between updates
    for k in range(3):
        frames = det["frame"][det["camera"] == k]
        assert np.array_equal(frames, np.arange(frames[0], frames[0] + len(frames)))  # none missing
        assert len(frames) >= 0.9 * 30 * (tel["t"][-1] - tel["t"][0])
    assert det["found"].mean() > 0.99
    assert result.stats["frame_to_command_s"]["median"] < 0.05
    # identification reads a new fix from the log's fix times, not from a changed value: a still sample
    # seen in new frames can give the same position twice
    from eddy_gym.identification.rig_telemetry import fresh_measurements, load_rig_telemetry

    rig = load_rig_telemetry(log)
    fix_t = rig["fix_t"]
    assert np.all(np.diff(fix_t[np.isfinite(fix_t)]) >= -1e-6)  # fix times never go back
    by_time, by_value = fresh_measurements(rig["meas"], fix_t), fresh_measurements(rig["meas"])
    assert by_time[policy_rows].mean() > 0.8, by_time[policy_rows].mean()  # cameras and updates both at 30 Hz
    assert np.all(by_time >= by_value)  # every changed value is a new fix (the converse fails on repeated pixels)
    new_t = fix_t[by_time]
    assert np.all(np.diff(new_t) > 0) and np.all(new_t <= tel["t"][by_time] + 0.05)
    assert truth["state"] == "disarmed" and emulator.device.counters.trips == 0


class _Corrupted:
    """Wraps a policy and passes its actions through ``corrupt`` from the ``after``-th prediction on."""

    def __init__(self, inner: Any, after: int, corrupt: Any) -> None:
        self.inner, self.after, self.corrupt, self.calls = inner, after, corrupt, 0

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        self.calls += 1
        a, s = self.inner.predict(obs, state, episode_start, deterministic)
        return (self.corrupt(np.asarray(a)) if self.calls > self.after else a), s

    def reset(self, mask: Any = None) -> None:
        self.inner.reset(mask)


def test_non_finite_policy_output_zeroes_and_disarms(emulator, pid, hold_currents, tmp_path) -> None:
    result, log = run(
        emulator, _Corrupted(pid, 30, lambda a: np.full_like(a, np.nan)), tmp_path, hold_currents, duration=5.0
    )
    assert result.exit_code == 1 and "policy returned" in result.reason and "\n" not in result.reason
    tel = read_telemetry(log)
    assert np.all(np.isfinite(tel["i_cmd"]))  # nothing non-finite was ever sent or logged as sent
    assert (csv_columns(log)["phase"] == 1).sum() >= 29  # the rows up to the fault are kept
    assert emulator.device.truth()["state"] == "disarmed"
    last = list(emulator.device.history)[-2:]  # zero first, then disarm
    assert last[0][0] == "set" and np.all(np.array(last[0][1]) == 0.0) and last[1][0] == "disarm"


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
    tel, cols = read_telemetry(log), csv_columns(log)
    rows = cols["phase"] == 1
    assert rows.sum() >= 29 and np.all(np.isfinite(tel["meas"][rows]))


def test_open_loop_and_a_trained_model_run_unchanged(emulator, hold_currents, tmp_path) -> None:
    result, _ = run(emulator, OpenLoopPolicy(SYSTEM, trajectory=HOLD), tmp_path, hold_currents, duration=2.0)
    assert result.completed, result.reason
    model = Path(__file__).resolve().parents[1] / "agents" / "models" / "ppo-residual-5coil-s0.zip"
    policy = resolve_policy(str(model), SYSTEM, trajectory="hold")  # what the CLI builds
    with Emulator(SYSTEM, trajectory=HOLD, seed=8) as fresh:  # the first run left the sample sinking
        fresh.write_camera_file(tmp_path / "cams.yaml")
        result, log = run(fresh, policy, tmp_path, hold_currents, duration=3.0)
    assert result.completed, result.reason
    tel, rows = read_telemetry(log), csv_columns(log)["phase"] == 1
    assert rmse_mm(tel["t"][rows], tel["meas"][rows], tel["ref"][rows], settle=0.0) < 2.0


def test_actions_outside_the_action_space_stop_the_run(emulator, pid, hold_currents, tmp_path) -> None:
    result, log = run(emulator, _Corrupted(pid, 10, lambda a: a * 1.5 + 0.2), tmp_path, hold_currents, duration=5.0)
    assert result.exit_code == 1 and "in [-1, 1]" in result.reason
    assert np.all(np.abs(read_telemetry(log)["i_cmd"]) <= 100.0)


def test_a_sample_never_steady_times_out_the_hold(emulator, pid, hold_currents, tmp_path) -> None:
    t0 = time.monotonic()
    result, log = run(emulator, pid, tmp_path, hold_currents, duration=5.0, hold_timeout=1.5, steady_tolerance=1e-9)
    assert result.exit_code == 1 and "not detected steadily within 1.5 s" in result.reason
    assert time.monotonic() - t0 < 5.0
    assert emulator.device.truth()["state"] == "disarmed"
    cols = csv_columns(log)
    assert np.all(cols["phase"] == 0) and len(cols["t"]) >= 40  # the hold rows were written as they happened


def test_stop_during_the_hold_keeps_its_rows(emulator, pid, hold_currents, tmp_path) -> None:
    t0 = time.monotonic()
    result, log = run(
        emulator, pid, tmp_path, hold_currents, duration=5.0,
        stop_requested=lambda: 15 if time.monotonic() - t0 > 0.5 else None, steady_updates=1000,
    )  # fmt: skip
    assert result.exit_code == 128 + 15
    cols = csv_columns(log)
    assert len(cols["t"]) >= 2 and np.all(cols["phase"] == 0)  # ~15 hold rows in 0.5 s; 2 even when loaded
    assert emulator.device.truth()["state"] == "disarmed"


def test_losing_the_fix_times_out(emulator, pid, hold_currents, tmp_path, monkeypatch) -> None:
    from hardware_bridge.localization import Fix, Localizer

    original = Localizer.update
    state = {"n": 0}

    def blind_after_60(self: Localizer, results: Any, now: float) -> Fix:
        fix = original(self, results, now)
        state["n"] += 1
        if state["n"] > 60:
            return Fix(np.full(3, np.nan), False, fix.new, fix.used & False, float("nan"), float("nan"))
        return fix

    monkeypatch.setattr(Localizer, "update", blind_after_60)
    result, _ = run(emulator, pid, tmp_path, hold_currents, duration=10.0, lost_timeout=0.3)
    assert result.exit_code == 1 and "no position for" in result.reason and "limit 0.3 s" in result.reason


def test_a_malformed_reply_mid_run_is_a_driver_fault(emulator, pid, hold_currents, tmp_path) -> None:
    device = emulator.device
    original = device.handle

    def garbling(line: bytes, conn: Any) -> bytes:
        reply = original(line, conn)
        return b'{"ok": true, "state": "armed", "currents": [NaN]}\n' if device.counters.sets == 50 else reply

    device.handle = garbling
    result, _ = run(emulator, pid, tmp_path, hold_currents, duration=10.0)
    assert result.exit_code == 1 and result.reason.startswith("driver fault: set:")
    assert device.truth()["state"] == "disarmed"


def test_the_four_coil_rig_runs_too(tmp_path) -> None:
    system = eddy_gym.load_system("4coil")
    rig = RigSystem.of(system)
    traj = make_trajectory("hold", system.workspace)
    policy = PidSqpPolicy(system, strategy="min-delta", trajectory=traj)
    with Emulator(system, trajectory=traj, seed=1) as emu:
        hold = tuple(start_currents(system, traj.start))
        log = tmp_path / "run.csv"
        result, _ = run_rollout(
            policy, EnvSpec.from_parts(system.name, rig.layout, 30.0), rig, traj, emu.driver_url,
            emu.served_cameras(), log, RolloutConfig(duration=3.0, hold_currents=hold),
        )  # fmt: skip
        assert result.completed, result.reason
        assert np.linalg.norm(emu.device.truth()["position"] - traj.start) < 2e-3
    assert read_telemetry(log)["i_cmd"].shape[1] == 4


@pytest.mark.parametrize("plant", ["nominal", "rig"])
def test_identify_reads_back_the_emulators_plant_from_a_30_s_rollout_log(plant: str, tmp_path: Path) -> None:
    """End to end: emulate, a 30 s rollout along a random path, identify on the bridge's log alone;
    the parameters come back within tolerance of the emulator's true plant (its camera errors are
    the rendered images', so on the rig plant only its physical errors apply). Min-power, as an
    identification trial runs (docs/plant.md): with min-delta's wandering currents the rig plant's
    calibration error leaves the force scale open by about +-45% on this 30 s path (its std says so)."""
    from eddy_gym.identification import identify_file

    path = make_trajectory("random", SYSTEM.workspace, np.random.default_rng(3), duration=30.0, settle=2.0)
    with Emulator(SYSTEM, trajectory=path, seed=11, plant=plant) as emu:
        emu.write_camera_file(tmp_path / "cams.yaml")
        policy = PidSqpPolicy(SYSTEM, strategy="min-power", trajectory=path)
        log = tmp_path / "run.csv"
        result, _ = run_rollout(
            policy, SPEC, RIG, path, emu.driver_url, load_cameras(tmp_path / "cams.yaml"), log,
            RolloutConfig(duration=30.0, hold_currents=tuple(start_currents(SYSTEM, path.start))),
        )  # fmt: skip
        truth = emu.device.truth()["plant"]
    assert result.completed, result.reason
    try:
        ident = identify_file(log, SYSTEM)
    except ValueError as exc:  # say how the loop and the cameras kept time on this machine
        raise AssertionError(f"{exc}; rollout stats: {result.stats}") from None
    assert ident.fit["estimator"].startswith("instrumental")  # the path moves: the reference instruments work
    assert ident.force_scale.value == pytest.approx(truth["force_gain"], rel=0.15)
    assert ident.weight_N.value == pytest.approx(truth["weight_N"], rel=0.15)
    assert ident.lag_s.value == pytest.approx(truth["lag_s"], rel=0.2)


class _Terminal(io.StringIO):
    """A text stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_the_status_line_draws_only_on_a_terminal_and_at_most_twice_a_second() -> None:
    from hardware_bridge.status_line import StatusLine

    now = [0.0]
    term = _Terminal()
    line = StatusLine(term, clock=lambda: now[0])
    assert line.show("first, longer") and not line.show("too soon")  # 0 s after: not redrawn
    now[0] = 0.6
    assert line.show("second")
    line.close()
    assert term.getvalue() == "\rfirst, longer\rsecond       \n"  # padded over the longer line, then ended
    for stream, enabled in ((io.StringIO(), True), (_Terminal(), False)):  # a pipe, or --no-progress
        off = StatusLine(stream, enabled=enabled)
        assert not off.active and not off.show("x", force=True)
        off.close()
        assert stream.getvalue() == ""


def test_a_rollout_reports_its_status_after_every_update(emulator, pid, hold_currents, tmp_path) -> None:
    from hardware_bridge.status_line import format_rollout_status

    seen: list[Any] = []
    cams = load_cameras(tmp_path / "cams.yaml")
    result, _ = run_rollout(
        pid, SPEC, RIG, HOLD, emulator.driver_url, cams, tmp_path / "run.csv",
        RolloutConfig(duration=3.0, hold_currents=hold_currents), on_update=seen.append,
    )  # fmt: skip
    assert result.completed, result.reason
    assert len(seen) == result.rows  # one status per logged update
    phases = [s.phase for s in seen]
    assert phases[0] == "hold" and phases[-1] == "policy" and phases == sorted(phases)  # hold, then policy
    assert [s.t_s for s in seen] == sorted(s.t_s for s in seen)
    last = seen[-1]
    assert last.policy_t_s == pytest.approx(3.0, abs=0.05) and last.duration_s == 3.0
    assert last.rmse_m == pytest.approx(result.stats["rmse_measured_mm"] * 1e-3, rel=1e-9)
    assert last.late_updates == result.stats["late_updates"] and last.missed_updates == result.stats["missed_updates"]
    assert 0.8 <= last.fix_rate <= 1.0  # cameras and updates both at 30 Hz
    text = format_rollout_status(last)
    assert "policy" in text and f"{last.rmse_m * 1e3:.3f} mm" in text and "fixes" in text
    assert "hold" in format_rollout_status(seen[0]) and "RMSE -" in format_rollout_status(seen[0])


def _shifted(camera: Any, offset: np.ndarray) -> Any:
    """``camera`` with a calibration that places every point ``offset`` (m) away: P' = P [I d; 0 1]."""
    import dataclasses

    shift = np.eye(4)
    shift[:3, 3] = offset
    return dataclasses.replace(camera, projection=camera.projection @ shift)


def test_a_miscalibrated_camera_pair_never_hands_over(emulator, pid, hold_currents, tmp_path) -> None:
    """Cameras 1 and 2 share a calibration error that places every point 15 mm off: that pair is
    perfectly consistent at the wrong point (a two-view fix there used to hand over 15 mm off), and no
    three views agree.  Two-view fixes never hand over and none lies near a fix of three views, so the
    run times out in the hold, saying why."""
    from eddy_gym.sensing.cameras import save_cameras

    cams = load_cameras(tmp_path / "cams.yaml")
    for k in (1, 2):
        cams[k] = _shifted(cams[k], np.array([0.015, 0.0, 0.0]))
    save_cameras(cams, tmp_path / "cams.yaml", extra={"driver": emulator.driver_url})
    result, log = run(emulator, pid, tmp_path, hold_currents, duration=3.0, hold_timeout=2.0)
    assert result.exit_code == 1 and "not detected steadily within 2 s" in result.reason, result.reason
    assert "consecutive fixes of 3 views" in result.reason
    cols = csv_columns(log)
    assert np.all(cols["phase"] == 0)
    assert np.all(cols["fix_views"] < 3) and np.all(np.isnan(cols["meas_x"]))  # no fix accepted at all
    assert result.stats["rejected_two_view_fixes"] > 20  # the wrong but consistent pair, every frame
    assert emulator.device.truth()["state"] == "disarmed"


def test_fix_times_and_views_are_logged_and_fixes_inconsistent_with_the_estimate_are_dropped(
    emulator, pid, hold_currents, tmp_path
) -> None:
    """Each row logs its fix's time (the mean arrival of its frames, before the update) and views; with
    a prediction gate tighter than the sample's own jitter, fixes are rejected as inconsistent and
    counted, with code 3 in the log."""
    result, log = run(emulator, pid, tmp_path, hold_currents, duration=2.0)
    assert result.completed, result.reason
    cols = csv_columns(log)
    ok = np.isfinite(cols["meas_t"])
    views = cols["fix_views"][ok]
    # a camera's frame late for its update gives two views (11% of the updates beside the full suite)
    assert ok.mean() > 0.8 and np.all(views >= 2) and (views == 3).mean() > 0.7
    assert np.all(cols["meas_t"][ok] <= cols["t"][ok] + 1e-9) and np.all(cols["t"][ok] - cols["meas_t"][ok] < 0.1)
    for k in range(3):  # the fix stands for its frames: their mean arrival time
        three = ok & (cols["fix_views"] == 3)
        assert np.all(np.abs(cols[f"cam{k}_t"][three] - cols["meas_t"][three]) < 0.02)
    assert result.stats["rejected_by_prediction"] == 0
    result, log = run(emulator, pid, tmp_path, hold_currents, duration=2.0, prediction_gate=1e-6, lost_timeout=5.0)
    cols = csv_columns(log)
    gated = result.stats["rejected_by_prediction"]
    assert gated > 20 and np.count_nonzero(cols["fix_rejected"] == 3) == gated
    assert result.stats["largest_prediction_miss_mm"] > 1e-3


def test_replay_reproduces_the_runs_fixes_and_commands_offline(emulator, pid, hold_currents, tmp_path) -> None:
    """The run's own policy and settings on its recorded frames, at its update times: the same fixes and
    the same commands (a frame that arrived between an update's start and its drain is the only way
    to differ); another calibration of camera 2 changes what is measured."""
    from hardware_bridge.replay import replay, telemetry_path_of, write_replay

    result, log = run(emulator, pid, tmp_path, hold_currents, duration=3.0)
    assert result.completed, result.reason
    det = detection_log_path(log)
    assert telemetry_path_of(det) == log
    cams = load_cameras(tmp_path / "cams.yaml")
    policy = PidSqpPolicy(SYSTEM, strategy="min-delta", trajectory=HOLD)
    rep = replay(det, cams, policy, SPEC, RIG, HOLD)
    cols = csv_columns(log)
    assert rep.updates == len(cols["t"]) and rep.policy_updates == int(np.sum(cols["phase"] == 1))
    assert rep.fixes_matching_the_run >= 0.95 * rep.fixes > 0, rep.summary()
    assert rep.command_difference_A["median"] < 1e-6, rep.summary()
    assert abs(rep.rmse_measured_mm - result.stats["rmse_measured_mm"]) < 0.02, (rep.summary(), result.stats)
    out = write_replay(rep, tmp_path / "replay.csv", 5)
    back = csv_columns(out)
    np.testing.assert_allclose(back["i_cmd_recorded_0"], cols["i_cmd_0"], atol=1e-9)
    cams[2] = _shifted(cams[2], np.array([0.015, 0.0, 0.0]))
    shifted = replay(det, cams, PidSqpPolicy(SYSTEM, strategy="min-delta", trajectory=HOLD), SPEC, RIG, HOLD)
    assert shifted.fixes_matching_the_run == 0 and shifted.rejected["two-view"] + shifted.rejected["inconsistent"] > 0


def test_replay_cli_takes_the_run_from_its_sidecar_and_names_bad_input(emulator, tmp_path, capsys) -> None:
    """``eddy-gym replay run-detections.csv`` alone: system, trajectory, cameras, policy and fix settings
    come from the run's sidecar, which ``eddy-gym rollout`` wrote."""
    from eddy_cli.main import main

    log = tmp_path / "run.csv"
    assert main(["rollout", "--trajectory", "hold", "--duration", "1", "--driver", emulator.driver_url,
                 "--cameras", str(tmp_path / "cams.yaml"), "--log", str(log), "--no-progress"]) == 0  # fmt: skip
    capsys.readouterr()
    det = detection_log_path(log)
    assert main(["replay", str(det), "--out", str(tmp_path / "replay.csv")]) == 0
    out = capsys.readouterr().out
    assert "with pid-sqp (" in out and ", hold)" in out and "equal to the run's" in out, out
    assert (tmp_path / "replay.csv").is_file()
    sidecar = log.with_suffix(".json")
    side = json.loads(sidecar.read_text())
    assert side["tuning"] == "paper"
    sidecar.write_text(json.dumps({**side, "tuning": "tuned", "observer": "force-scale"}))
    # the run's pid-sqp options go with its own policy; another policy is replayed without them
    assert main(["replay", str(det), "--policy", "open-loop"]) == 0, capsys.readouterr().err
    assert "with open-loop (" in capsys.readouterr().out
    bad = tmp_path / "bad-detections.csv"
    bad.write_text("camera,frame\n0,1\n")
    assert main(["replay", str(bad), "--log", str(log)]) == 2
    assert "lacks the columns" in capsys.readouterr().err
    assert main(["replay", str(log)]) == 2
    assert "<log>-detections.csv" in capsys.readouterr().err


def test_the_baseline_holds_through_a_lens_blur_and_bubbles(tmp_path) -> None:
    """The emulator's cameras through a distorting lens (its coefficients in the camera file), with a
    10 ms exposure and a bubble on 5% of the frames, holding a point 12 mm off the centre on each axis
    (at the centre, every camera's principal point, the lens moves nothing): the run hands over and
    holds, the bubbles cost views, and the run's fixes are those of the lens model: replayed offline
    with the camera file's coefficients they are the run's, without them they are off.

    The RMSE is held to the hold's 2 mm, not to the run without effects: at the centre, measured
    alone, it was 0.52 against 0.47 mm, but the effects cost the emulator about 8 ms of rendering per
    frame in the test's own process, and beside a loaded test worker that made late frames and
    0.68-0.87 mm."""
    from dataclasses import replace

    from hardware_bridge.image_effects import ImageEffects
    from hardware_bridge.replay import replay

    off = make_trajectory("hold", SYSTEM.workspace, point=SYSTEM.workspace.mean(axis=1) + [0.012, -0.012, 0.012])
    currents = tuple(start_currents(SYSTEM, off.start))

    def policy() -> PidSqpPolicy:
        return PidSqpPolicy(SYSTEM, strategy="min-delta", trajectory=off)

    def hold_with(effects: ImageEffects, folder: Path) -> tuple[float, int, int, Path]:
        folder.mkdir()
        with Emulator(SYSTEM, trajectory=off, seed=11, effects=effects) as emu:
            emu.write_camera_file(folder / "cams.yaml")
            assert load_cameras(folder / "cams.yaml")[0].distortion == effects.distortion
            result, log = run(emu, policy(), folder, currents, duration=4.0, trajectory=off)
            bubbles = sum(r.bubbles for r in emu.camera_server.renderers)
            assert np.linalg.norm(emu.device.truth()["position"] - off.start) < 2e-3
        assert result.completed, result.reason
        cols, tel = csv_columns(log), read_telemetry(log)
        rows = cols["phase"] == 1
        rmse = rmse_mm(tel["t"][rows], tel["meas"][rows], tel["ref"][rows], settle=0.0)
        return rmse, int(np.sum(cols["fix_views"] == 2)), bubbles, log

    lens = (-0.5, 0.2, 0.0008, -0.0005, 0.0)  # a strong barrel: the workspace spans the inner 30% of the image
    rmse, two_view, bubbles, log = hold_with(ImageEffects(lens, 0.01, 0.05), tmp_path / "effects")
    rmse0, two_view0, bubbles0, _ = hold_with(ImageEffects(), tmp_path / "plain")
    assert bubbles > 5 and bubbles0 == 0
    assert rmse < 2.0 and rmse0 < 2.0, (rmse, rmse0)
    assert two_view > two_view0, (two_view, two_view0)
    cams = load_cameras(tmp_path / "effects" / "cams.yaml")
    recorded = np.stack([csv_columns(log)[f"meas_{a}"] for a in "xyz"], axis=1)

    def replayed_offset_mm(cameras: list[Any]) -> float:
        """The median distance (mm) of the replayed fixes from the run's."""
        rep = replay(detection_log_path(log), cameras, policy(), SPEC, RIG, off)
        fixes = np.array([row[2:5] for row in rep.rows], dtype=float)
        both = np.all(np.isfinite(fixes), axis=1) & np.all(np.isfinite(recorded), axis=1)
        assert both.mean() > 0.5, both.mean()
        return float(np.median(np.linalg.norm(fixes[both] - recorded[both], axis=1)) * 1e3)

    assert replayed_offset_mm(cams) < 1e-6
    lensless = replayed_offset_mm([replace(c, distortion=()) for c in cams])
    assert lensless > 0.04, lensless  # 0.087 mm measured
