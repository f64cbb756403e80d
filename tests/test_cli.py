"""The ``eddy-gym`` command: physics subcommands and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import eddy_gym
from eddy_cli.main import main
from eddy_gym.physics import sphere_alpha


def test_field_prints_the_force_of_the_system(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["field", "--system", "5coil", "--at", "0,0,25", "--currents", "0,0,0,0,60"]) == 0
    out = capsys.readouterr().out
    s = eddy_gym.load_system("5coil")
    f = s.force([0, 0, 0.025], [0, 0, 0, 0, 60], sphere_alpha(0.01, 3.5e7, 14.5e3)) * 1e6
    line = next(li for li in out.splitlines() if li.startswith("force (uN)"))
    printed = np.array(line.split("[")[1].rstrip("]").split(), dtype=float)
    np.testing.assert_allclose(printed, f, atol=1e-3)


def test_export_writes_a_loadable_calibration(tmp_path: Path) -> None:
    out = tmp_path / "five.yaml"
    assert main(["export", "5coil", str(out)]) == 0
    again = eddy_gym.load_system(out)
    np.testing.assert_array_equal(again.actuation([0, 0, 0.02]), eddy_gym.load_system("5coil").actuation([0, 0, 0.02]))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["field", "--system", "7coil"], "unknown coil system '7coil'"),
        (["field", "--at", "1,2"], "--at (mm): expected 3 values"),
        (["field", "--currents", "1,2,3,4,500"], "must be <= 100 A"),
        (["info", "--system", "missing.yaml"], "does not exist"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_no_traceback(argv: list[str], message: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "eddy_cli", *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_evaluate_writes_the_summary_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    out = tmp_path / "run"
    assert (
        main(["evaluate", "--trials", "1", "--trajectory", "hold", "--out", str(out), "--no-progress", "--no-figures"])
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "system",
        "trajectory",
        "policy",
        "strategy",
        "trials",
        "rmse_mm",
        "switches",
        "mean_power_A2",
        "lost_trials",
    ):
        assert key in summary
    assert summary["system"] == "5coil" and summary["policy"] == "pid-sqp" and summary["strategy"] == "min-delta"
    trial = summary["trials"][0]
    assert set(trial) >= {"seed", "rmse_mm", "switches", "mean_power_A2", "lost"} and trial["seed"] == 0
    assert summary["rmse_mm"]["mean"] == pytest.approx(trial["rmse_mm"]) and trial["rmse_mm"] < 1.0
    header = (out / "trial_0.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "ref_x", "ref_y", "ref_z"] and "i_cmd_4" in header and "est_z" in header
    assert "mean RMSE" in capsys.readouterr().out


def test_islands_prints_the_table_of_the_islands_found(capsys: pytest.CaptureFixture[str]) -> None:
    from baselines import stable_islands

    assert main(["islands", "--system", "4coil", "--at", "0,0,57", "--starts", "16"]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = next(li for li in lines if "open-loop stable islands at 0,0,57 mm" in li)
    count = int(head.split()[0])
    assert count >= 1
    assert "margin (mN/m)" in lines[lines.index(head) + 1]
    rule = next(k for k, li in enumerate(lines) if li and set(li) == {"-"})
    rows = [li.split() for li in lines[rule + 1 :] if li.strip()]
    assert len(rows) == count
    # the same search, run directly: the table lists exactly these islands, in this order
    s = eddy_gym.load_system("4coil")
    alpha = float(sphere_alpha(0.01, 3.5e7, s.frequency))
    islands = stable_islands(s, [0.0, 0.0, 0.057], [0.0, 0.0, 56e-6], alpha, n_starts=16, seed=0)
    assert len(islands) == count
    n = s.n_coils
    for k, (row, isl) in enumerate(zip(rows, islands, strict=True)):
        assert len(row) == 1 + n + 1 + 3 and int(row[0]) == k + 1
        values = np.array(row[1:], dtype=float)
        np.testing.assert_allclose(values[:n], isl.currents, atol=0.05 + 1e-9)
        assert values[n] == pytest.approx(isl.margin * 1e3, abs=0.005 + 1e-9)
        np.testing.assert_allclose(values[n + 1 :], isl.stiffness * 1e3, atol=0.005 + 1e-9)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--system", "6coil"], "unknown coil system '6coil'"),
        (["evaluate", "--strategy", "fastest"], "invalid choice: 'fastest'"),
        (["evaluate", "--policy", "models/none.zip"], "unknown policy 'models/none.zip'"),
        (["evaluate", "--trials", "-2"], "--trials must be in [1, 10000], got -2"),
        (["evaluate", "--trials", "100001"], "--trials must be in [1, 10000], got 100001"),
        (["evaluate", "--seed", "-1"], "--seed must be in [0,"),
        (["evaluate", "--trajectory", "spiral"], "invalid choice: 'spiral'"),
        (["islands", "--at", "0,0,90"], "outside the workspace"),
    ],
)
def test_evaluate_bad_input_is_one_line(argv: list[str], message: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "eddy_cli", *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
