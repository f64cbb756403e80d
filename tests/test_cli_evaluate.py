"""`eddy-gym evaluate` as a user runs it: interrupted runs keep what finished, folders never collide."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eddy_cli.common import OBSERVER_CHOICES, RANDOMIZE_CHOICES, START_CHOICES, STRATEGY_CHOICES, TUNING_CHOICES
from eddy_cli.main import main

FAST = ["--trajectory", "hold", "--no-progress", "--no-figures"]


def _cli(*argv: str, cwd: Path | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "eddy_cli", *argv],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])},
    )


def test_the_cli_choices_are_the_library_ones() -> None:
    from baselines import OBSERVERS, STARTS, STRATEGIES, TUNING_NAMES
    from eddy_gym.plant.randomization import RANDOMIZATION_LEVELS

    assert STRATEGY_CHOICES == STRATEGIES and RANDOMIZE_CHOICES == RANDOMIZATION_LEVELS
    assert OBSERVER_CHOICES == OBSERVERS and START_CHOICES == STARTS and TUNING_CHOICES == TUNING_NAMES


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_keeps_the_finished_trials(tmp_path: Path, signum: int, status: int) -> None:
    out = tmp_path / "run"
    proc = _cli("evaluate", "--trials", "40", "--out", str(out), *FAST)
    summary = out / "summary.json"
    log = out / "trials.jsonl"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline:
            if log.exists() and log.read_text().endswith("\n"):  # a trial finished
                break
            if proc.poll() is not None:
                pytest.fail(f"evaluate ended early: {proc.communicate()}")
            time.sleep(0.2)
        else:
            pytest.fail("no trial finished in time")
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr and "SystemError" not in stderr
    assert "interrupted: kept" in stderr and len(stderr.strip().splitlines()) <= 2
    doc = json.loads(summary.read_text())
    kept = doc["trials"]
    assert doc["complete"] is False and 1 <= len(kept) < 40
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert sorted(lines, key=lambda t: t["seed"]) == kept  # the trial log and the final summary agree
    csvs = sorted(out.glob("trial_*.csv"))
    assert len(csvs) == len(kept) and {f"trial_{t['seed']}.csv" for t in kept} == {p.name for p in csvs}
    assert not list(out.glob("*.part"))


def test_two_runs_started_together_get_their_own_folders(tmp_path: Path) -> None:
    procs = [_cli("evaluate", "--trials", "1", "--seed", str(s), *FAST, cwd=tmp_path) for s in (0, 1)]
    results = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2
    seeds = sorted(json.loads((f / "summary.json").read_text())["trials"][0]["seed"] for f in folders)
    assert seeds == [0, 1]
    for f in folders:
        doc = json.loads((f / "summary.json").read_text())
        assert [p.name for p in f.glob("trial_*.csv")] == [f"trial_{doc['trials'][0]['seed']}.csv"]


def test_an_existing_out_is_refused_before_any_trial(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["evaluate", "--trials", "1", "--out", str(out), *FAST]) == 2
    err = capsys.readouterr().err
    assert "exists and is not empty" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert main(["evaluate", "--trials", "1", "--out", str(out), "--overwrite", *FAST]) == 0
    assert (out / "keep.txt").read_text() == "mine" and (out / "trial_0.csv").exists()
    file = tmp_path / "afile"
    file.write_text("x")
    assert main(["evaluate", "--trials", "1", "--out", str(file), *FAST]) == 2
    assert "is a file" in capsys.readouterr().err


def test_a_lost_trial_reports_when_it_was_lost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import numpy as np

    import eddy_cli.policies

    class NoCurrent:
        """Drops the sample: no current at all."""

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 5) if np.ndim(obs) == 2 else 5, np.float32), None

        def reset(self, mask=None) -> None:
            pass

    monkeypatch.setattr(eddy_cli.policies, "resolve_policy", lambda *a, **k: NoCurrent())
    out = tmp_path / "lost"
    assert main(["evaluate", "--trials", "1", "--out", str(out), *FAST]) == 0
    t = json.loads((out / "summary.json").read_text())["trials"][0]
    assert t["lost"] and t["rmse_mm"] is None and 0 < t["lost_at_s"] < 10 and t["rmse_until_lost_mm"] > 1.0
    text = capsys.readouterr().out
    assert f"lost at {t['lost_at_s']:.1f} s" in text and f"{t['rmse_until_lost_mm']:.3f}" in text
    assert "nan" not in text.lower()


def test_the_first_run_says_it_compiles(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from eddy_cli.common import compile_notice

    assert compile_notice(tmp_path) and "compiling the simulation and controller kernels" in capsys.readouterr().err
    (tmp_path / "stages.step-123.py311.nbi").write_text("")
    assert not compile_notice(tmp_path) and capsys.readouterr().err == ""


def test_help_shows_defaults_and_choices(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    text = capsys.readouterr().out
    assert "(default: 5coil)" in text and "{cube,excite,hold,random}" in text and "(default: min-delta)" in text
    assert "``" not in text


def test_the_progress_bar_names_the_system_not_its_object(capsys: pytest.CaptureFixture[str]) -> None:
    from baselines import PidSqpPolicy
    from eddy_gym import load_system
    from eddy_gym.evaluation import evaluate

    system = load_system("5coil")
    kw = {"trajectory_kwargs": {"duration": 11.0}}
    evaluate(PidSqpPolicy(system, trajectory="hold"), system, "hold", 1, 0, env_kwargs=kw, policy_name="pid-sqp")
    err = capsys.readouterr().err
    assert "pid-sqp on eddy-gym 5-coil stand-in" in err and "CoilSystem(" not in err


def test_an_out_folder_that_cannot_be_made_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    assert main(["evaluate", "--trials", "1", "--out", str(tmp_path / "file" / "sub"), *FAST]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "file" in err


def test_inputs_that_cannot_run_together_are_one_line_and_leave_no_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import eddy_gym
    from eddy_gym.calibration import save_calibration

    small = eddy_gym.CoilSystem(
        "short tank",
        eddy_gym.load_system("5coil").coils,
        workspace=np.array([[-0.025, 0.025], [-0.025, 0.025], [0.0, 0.019]]),
    )
    path = save_calibration(small, tmp_path / "short.yaml")
    out = tmp_path / "never"
    assert main(["evaluate", "--system", str(path), "--policy", "open-loop", "--out", str(out), *FAST]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "too small for a sphere of radius 10 mm" in err and not out.exists()
    assert main(["evaluate", "--seed", str(2**63 - 2), "--trials", "5", *FAST, "--out", str(out)]) == 2
    assert "--seed must be in [0, " in capsys.readouterr().err and not out.exists()


def test_the_compiled_baseline_reports_diagnostics_not_objects() -> None:
    from baselines import PidSqpPolicy

    policy = PidSqpPolicy("5coil")
    with pytest.raises(RuntimeError, match="compiled=False"):
        _ = policy.controller
    assert PidSqpPolicy("5coil", compiled=False).compiled is False


def test_the_start_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = {}
    for start in ("island", "zero"):
        out = tmp_path / start
        assert main(["evaluate", "--trials", "1", "--start", start, "--out", str(out), *FAST]) == 0
        runs[start] = json.loads((out / "summary.json").read_text())
        assert runs[start]["config"]["start"] == start
    # the zero start runs other currents: a different trial, not the same one relabelled
    assert runs["zero"]["trials"][0]["mean_power_A2"] < 0.5 * runs["island"]["trials"][0]["mean_power_A2"]
    capsys.readouterr()
    bad = ["evaluate", "--policy", "open-loop", "--start", "zero", "--out", str(tmp_path / "x"), *FAST]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert "--start zero applies to the pid-sqp policy only" in err and len(err.strip().splitlines()) == 1
    bad = ["evaluate", "--strategy", "reference", "--start", "zero", "--out", str(tmp_path / "y"), *FAST]
    assert main(bad) == 2
    assert "the 'reference' strategy starts from its plan; use start='island'" in capsys.readouterr().err
    from eddy_cli.policies import resolve_policy

    with pytest.raises(ValueError, match=r"unknown start 'bogus'; choose one of \['island', 'zero'\]"):
        resolve_policy("open-loop", "5coil", start="bogus")


def test_the_observer_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fs"
    args = ["evaluate", "--trials", "1", "--observer", "force-scale", "--out", str(out)]
    assert main([*args, *FAST]) == 0
    assert json.loads((out / "summary.json").read_text())["config"]["observer"] == "force-scale"
    capsys.readouterr()
    bad = ["evaluate", "--policy", "open-loop", "--observer", "force-scale", "--out", str(tmp_path / "x"), *FAST]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert "--observer force-scale applies to the pid-sqp policy only" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
