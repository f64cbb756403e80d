"""``eddy-gym emulate`` and ``eddy-gym rollout`` as separate processes: kills, signals, refusals.

Every process is started with a deadline and killed by the test if it outlives it.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import eddy_gym
from eddy_cli.main import main
from eddy_gym.evaluation.telemetry import read_telemetry
from eddy_gym.sensing.cameras import load_cameras, project, rig_cameras, save_cameras
from hardware_bridge.driver import CoilDriver
from hardware_bridge.transport import open_transport

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "eddy_cli"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Emulate:
    """``eddy-gym emulate`` in a subprocess, ready once its camera file appears."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        self.cams = tmp / "cams.yaml"
        self.proc = subprocess.Popen(
            [*CLI, "emulate", "--trajectory", "hold", "--cameras-out", str(self.cams), *extra],
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        deadline = time.monotonic() + 90
        while not self.cams.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                pytest.fail(f"emulator did not start: {self.proc.stdout.read() if self.proc.stdout else ''}")
            time.sleep(0.1)
        self.driver = yaml.safe_load(self.cams.read_text())["driver"]

    def close(self) -> str:
        """SIGTERM (a clean stop), SIGKILL if it lingers; returns its output."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        out, _ = self.proc.communicate(timeout=10)
        return out or ""


def _rollout(tmp: Path, emu: Emulate, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, "rollout", "--trajectory", "hold", "--driver", emu.driver, "--cameras", str(emu.cams),
         "--log", str(tmp / "run.csv"), *extra],
        env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _policy_rows(log: Path) -> int:
    lines = log.read_text().splitlines() if log.exists() else []
    if not lines:
        return 0
    k = lines[0].split(",").index("phase")
    return sum(1 for line in lines[1:] if line.count(",") > k and line.split(",")[k] in ("1", "1.0"))


def _wait_rows(log: Path, rows: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if _policy_rows(log) >= rows:
            return
        time.sleep(0.1)
    pytest.fail(f"no {rows} policy rows in {log} within {timeout} s")


def test_killing_the_emulator_stops_the_rollout_within_3_s_and_keeps_the_log(tmp_path: Path) -> None:
    emu = Emulate(tmp_path)
    ro = _rollout(tmp_path, emu, "--duration", "60")
    try:
        _wait_rows(tmp_path / "run.csv", 60, timeout=60)
        emu.proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        _, err = ro.communicate(timeout=10)
        took = time.monotonic() - t_kill
    finally:
        ro.kill()
        emu.close()
    assert ro.returncode == 1
    assert took < 3.0, took
    lines = [line for line in err.strip().splitlines() if "WARN" not in line]
    assert (
        len(lines) == 1 and lines[0].startswith("eddy-gym rollout: ") and ("driver" in lines[0] or "camera" in lines[0])
    )
    tel = read_telemetry(tmp_path / "run.csv")
    assert _policy_rows(tmp_path / "run.csv") >= 60  # everything up to the kill was kept
    side = json.loads((tmp_path / "run.json").read_text())
    assert side["exit_code"] == 1 and side["rows"] == len(tel["t"])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_zeroes_and_disarms_the_driver(tmp_path: Path, sig: signal.Signals) -> None:
    emu = Emulate(tmp_path)
    ro = _rollout(tmp_path, emu, "--duration", "60")
    try:
        _wait_rows(tmp_path / "run.csv", 30, timeout=60)
        ro.send_signal(sig)
        _, err = ro.communicate(timeout=10)
        status = CoilDriver(open_transport(emu.driver), 5, timeout=1.0)
        first = status.status()
        assert first.state == "disarmed"  # the emulator confirms
        time.sleep(1.0)
        assert np.max(np.abs(status.status().currents)) < 1.0
        status.close()
    finally:
        ro.kill()
        emu.close()
    assert ro.returncode == 128 + sig
    assert err.strip().startswith("eddy-gym rollout: stopped by signal") and len(err.strip().splitlines()) == 1


def test_rollout_completes_and_writes_its_sidecar(tmp_path: Path) -> None:
    emu = Emulate(tmp_path)
    try:
        ro = _rollout(tmp_path, emu, "--duration", "3", "--strategy", "min-power", "--tuning", "tuned")
        out, err = ro.communicate(timeout=90)
    finally:
        emu_out = emu.close()
    assert "emulator stopped: 1 connections" in emu_out and emu.proc.returncode == 0
    assert ro.returncode == 0, err
    assert out.startswith("completed 3 s of hold") and "RMSE of the measured position" in out
    side = json.loads((tmp_path / "run.json").read_text())
    assert side["strategy"] == "min-power" and side["tuning"] == "tuned"
    assert side["device"]["device"] == "eddy-gym emulator"
    assert side["stats"]["policy_updates"] == pytest.approx(90, abs=2)
    assert not emu.cams.exists()  # the emulator removes its camera file when it stops


@pytest.mark.parametrize(
    "args, words",
    [
        (["--driver", "tcp://10.1.2.3:5000"], "--confirm-hardware"),
        (["--driver", "serial:///dev/ttyUSB0?baud=115200"], "--confirm-hardware"),
        (["--driver", "ftp://x"], "driver URL"),
        (["--driver", "tcp://127.0.0.1:9", "--policy", "nope"], "unknown policy"),
    ],
)
def test_rollout_refusals_are_one_line(
    tmp_path: Path, args: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    cams = save_cameras(rig_cameras(eddy_gym.load_system("5coil").workspace), tmp_path / "c.yaml")
    capsys.readouterr()
    assert main(["rollout", "--cameras", str(cams), "--log", str(tmp_path / "r.csv"), *args]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r.csv").exists()


def test_unreachable_driver_is_a_one_line_fault(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cams = save_cameras(rig_cameras(eddy_gym.load_system("5coil").workspace), tmp_path / "c.yaml")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    argv = ["rollout", "--trajectory", "hold", "--driver", f"tcp://127.0.0.1:{port}", "--cameras", str(cams)]
    assert main([*argv, "--log", str(tmp_path / "r.csv")]) == 1
    assert "cannot connect to the driver" in capsys.readouterr().err


def test_calibrate_camera_writes_and_replaces_entries(tmp_path: Path) -> None:
    ws = eddy_gym.load_system("5coil").workspace
    cams = rig_cameras(ws)
    rng = np.random.default_rng(0)
    out = tmp_path / "cams.yaml"
    for cam in cams[:2]:
        pts = rng.uniform(ws[:, 0], ws[:, 1], (12, 3))
        px = project(cam.projection, pts)[0]
        csv = tmp_path / f"{cam.name}.csv"
        csv.write_text(
            "x_mm,y_mm,z_mm,u_px,v_px\n"
            + "\n".join(",".join(f"{v:.6f}" for v in [*p * 1e3, *q]) for p, q in zip(pts, px))
        )
        assert (
            main(["calibrate-camera", "--points", str(csv), "--name", cam.name, "--source", "1", "--out", str(out)])
            == 0
        )
    assert main(["calibrate-camera", "--points", str(tmp_path / "cam0.csv"), "--name", "cam0", "--out", str(out)]) == 0
    back = load_cameras(out)
    assert [c.name for c in back] == ["cam1", "cam0"]
    p = ws.mean(axis=1)
    assert np.allclose(project(back[1].projection, p)[0], project(cams[0].projection, p)[0], atol=1e-3)
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    assert main(["calibrate-camera", "--points", str(tmp_path / "bad.csv"), "--name", "c", "--out", str(out)]) == 2


def test_the_cli_and_the_runner_agree_on_the_fault_status() -> None:
    from eddy_cli.commands import hardware
    from hardware_bridge import runner

    assert hardware.EXIT_FAULT == runner.EXIT_FAULT
