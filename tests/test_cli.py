"""The ``eddy-gym`` command: physics subcommands and one-line errors."""

from __future__ import annotations

import importlib
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import eddy_gym
from eddy_cli.commands import physics
from eddy_cli.main import main
from eddy_gym.physics import sphere_alpha

Capsys = pytest.CaptureFixture[str]


@dataclass
class Run:
    """What one in-process ``eddy-gym`` command left: its exit status and output."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(capsys: Capsys, *argv: str) -> Run:
    """``eddy-gym ARGV`` in this process: the exit status (``main``'s, or an argument error's
    ``SystemExit``) and what it printed, as a subprocess would have reported them."""
    capsys.readouterr()
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return Run(code, out, err)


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
def test_bad_input_exits_2_with_one_line_and_no_traceback(argv: list[str], message: str, capsys: Capsys) -> None:
    proc = run_cli(capsys, *argv)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_evaluate_refuses_an_out_under_a_file_before_it_compiles(tmp_path: Path, capsys: Capsys) -> None:
    (tmp_path / "f").write_text("a file")
    proc = run_cli(capsys, "evaluate", "--trials", "1", "--out", str(tmp_path / "f" / "run"))
    assert proc.returncode == 2
    assert (
        proc.stderr.strip()
        == f"eddy-gym evaluate: error: --out {tmp_path / 'f' / 'run'}: {tmp_path / 'f'} is a file, not a folder"
    )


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
    islands = stable_islands(s, [0.0, 0.0, 0.057], [0.0, 0.0, 56e-6], alpha, n_starts=16, seed=0, warm=False)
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
        (["evaluate", "--policy", "models/none.zip"], "model file 'models/none.zip' does not exist"),
        (["evaluate", "--policy", "pid"], "unknown policy 'pid'"),
        (["evaluate", "--trials", "-2"], "--trials must be in [1, 10000], got -2"),
        (["evaluate", "--trials", "100001"], "--trials must be in [1, 10000], got 100001"),
        (["evaluate", "--seed", "-1"], "--seed: must be an integer >= 0, got '-1'"),
        (["evaluate", "--trajectory", "spiral"], "invalid choice: 'spiral'"),
        (["islands", "--at", "0,0,90"], "outside the workspace"),
    ],
)
def test_evaluate_bad_input_is_one_line(argv: list[str], message: str, capsys: Capsys) -> None:
    proc = run_cli(capsys, *argv)
    assert proc.returncode == 2 and message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- errors, never tracebacks
def assert_one_line_error(proc: Run, code: int, *fragments: str) -> None:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr, proc.stderr


def test_a_directory_given_as_calibration_is_one_line(tmp_path: Path, capsys: Capsys) -> None:
    folder = tmp_path / "calib.yaml"
    folder.mkdir()
    assert_one_line_error(run_cli(capsys, "info", "--system", str(folder)), 2, str(folder))


def test_an_unreadable_calibration_is_one_line(tmp_path: Path, capsys: Capsys) -> None:
    import os

    if os.geteuid() == 0:
        pytest.skip("root reads files whatever their mode")
    path = tmp_path / "secret.yaml"
    path.write_text("Coil_List: []\n")
    path.chmod(0)
    assert_one_line_error(run_cli(capsys, "info", "--system", str(path)), 2, "Permission denied", str(path))


def test_export_into_a_folder_or_a_missing_folder_is_one_line(tmp_path: Path, capsys: Capsys) -> None:
    assert_one_line_error(run_cli(capsys, "export", "5coil", str(tmp_path)), 2, str(tmp_path))
    missing = tmp_path / "no" / "such" / "five.yaml"
    assert_one_line_error(run_cli(capsys, "export", "5coil", str(missing)), 2, str(missing))


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["islands", "--seed", "-1"], "--seed"),
        (["islands", "--starts", "0"], "--starts"),
        (["islands", "--weight", "nan"], "--weight"),
        (["islands", "--weight", "-5"], "--weight"),
        (["islands", "--radius", "0"], "--radius"),
        (["field", "--radius", "-1"], "--radius"),
        (["field", "--conductivity", "inf"], "--conductivity"),
        (["evaluate", "--seed", "-1"], "--seed"),
        (["reproduce", "--seed", "-3"], "--seed"),
    ],
)
def test_out_of_range_arguments_exit_2_without_traceback(argv: list[str], fragment: str, capsys: Capsys) -> None:
    proc = run_cli(capsys, *argv)
    assert proc.returncode == 2 and fragment in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert "error" in proc.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize("at", ["0,0,0", "0,0,5", "20,0,25", "0,-24.9,25"])
def test_islands_refuses_points_less_than_a_radius_inside_the_workspace(at: str, capsys: Capsys) -> None:
    assert_one_line_error(
        run_cli(capsys, "islands", "--at", at), 2, "at least one sphere radius (10 mm) inside the workspace"
    )


def test_field_at_a_source_says_why_instead_of_printing_nan(capsys: Capsys) -> None:
    # the 5-coil system's coil 5 is a dipole at (0, 0, -45) mm
    proc = run_cli(capsys, "field", "--at", "0,0,-45.5", "--currents", "0,0,0,0,10")
    assert_one_line_error(proc, 2, "within 1 mm of source", "the field of a point dipole is infinite")
    assert "nan" not in proc.stdout.lower()


def test_control_characters_in_names_are_escaped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import yaml

    from .conftest import REAL_CALIBRATIONS

    doc = yaml.safe_load(REAL_CALIBRATIONS["Navion"].read_text())
    doc["System_Name"] = "Evil\x1b[2J\x07"
    doc["Coil_List"][0] = "C\x1b]0;pwned\x07"
    doc["C\x1b]0;pwned\x07"] = doc.pop("Coil_0")
    path = tmp_path / "evil.yaml"
    path.write_text(yaml.safe_dump(doc))  # safe_dump writes the escapes as "\e" and "\a"
    assert main(["info", "--system", str(path)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out
    assert "Evil\\x1b[2J\\x07" in out and "C\\x1b]0;pwned\\x07" in out
    doc["Coil_0"] = doc["C\x1b]0;pwned\x07"]
    doc["Coil_0"]["Source_List"].append("S\x1b[31m")  # an error message naming it is escaped too
    path.write_text(yaml.safe_dump(doc))
    assert main(["info", "--system", str(path)]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "S\\x1b[31m" in err and len(err.strip().splitlines()) == 1


def test_keyboard_interrupt_is_one_line_exit_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    cli = importlib.import_module("eddy_cli.main")  # the package re-exports main, hiding the module

    def interrupted(args: object) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(physics, "cmd_info", interrupted)
    assert cli.main(["info"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["eddy-gym info: interrupted"]


def test_a_real_sigint_is_one_line_exit_130() -> None:
    import signal
    import time

    # islands with many starts runs for minutes; interrupt it as Ctrl-C would, once main() is running
    # a short search first compiles and loads every kernel (a fresh clone has no numba cache), so the
    # interrupt lands in the long search itself, not in the compiler
    # (the default Ctrl-C handler is restored first: a shell starts background jobs with SIGINT ignored,
    # and a CI runner may run us as one)
    code = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "import sys, io, contextlib; from eddy_cli import main; "
        "contextlib.redirect_stdout(io.StringIO()).__enter__(); main(['islands', '--starts', '2']); "
        "sys.stdout = sys.__stdout__; print('ready', file=sys.stderr, flush=True); "
        "sys.exit(main(['islands', '--starts', '100000']))"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr.readline() == "ready\n"
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["eddy-gym islands: interrupted"], err


def big_calibration(tmp_path: Path, n_coils: int = 500, n_sources: int = 4) -> Path:
    """A valid calibration whose ``info`` output (one line per source, ~250 kB) is several pipe buffers.

    It must be: output that fits the pipe (64 KiB by default on Linux) can be written whole
    before the reader goes away, and the command then rightly exits 0.
    """
    from eddy_gym.calibration import Coil, CoilSystem, DipoleSource, save_calibration

    angles = np.linspace(0, 2 * np.pi, n_coils, endpoint=False)
    coils = tuple(
        Coil(
            f"Coil_{k}",
            tuple(
                DipoleSource(f"Src_{j}", np.array([0.2 * np.cos(a), 0.2 * np.sin(a), 0.01 * j]), np.eye(3)[2], 1e-6)
                for j in range(n_sources)
            ),
        )
        for k, a in enumerate(angles)
    )
    system = CoilSystem("big", coils, workspace=np.array([[-0.05, 0.05], [-0.05, 0.05], [-0.05, 0.05]]))
    return save_calibration(system, tmp_path / "big.yaml")


def test_broken_pipe_is_quiet(tmp_path: Path) -> None:
    """``eddy-gym info | head -1``: the reader goes away; no traceback, exit status 141 (128 + SIGPIPE)."""
    path = big_calibration(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "eddy_cli", "info", "--system", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    first = proc.stdout.readline()
    proc.stdout.close()  # as `head -1` exits
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert first.startswith(b"big: 500 coils")
    assert "Traceback" not in err and "Exception ignored" not in err and err == "", err
    assert proc.returncode == 141


def test_debug_flag_reraises_and_bugs_keep_their_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    cli = importlib.import_module("eddy_cli.main")  # the package re-exports main, hiding the module

    assert cli.main(["info", "--system", "7coil"]) == 2
    with pytest.raises(cli.CliError, match="unknown coil system '7coil'"):
        cli.main(["--debug", "info", "--system", "7coil"])

    def bug(args: object) -> int:
        raise ZeroDivisionError("an internal bug")

    monkeypatch.setattr(physics, "cmd_info", bug)
    with pytest.raises(ZeroDivisionError):  # not ours: propagates, so Python prints its traceback
        cli.main(["info"])

    def internal_value_error(args: object) -> int:
        raise ValueError("an internal ValueError, not a user error")

    monkeypatch.setattr(physics, "cmd_info", internal_value_error)
    with pytest.raises(ValueError, match="internal"):
        cli.main(["info"])


def test_the_console_script_and_python_m_run_main_and_help_stays_light() -> None:
    """``eddy-gym`` is ``eddy_cli.main:main``; ``python -m eddy_cli --help`` runs it in a fresh
    process and imports none of the heavy libraries (the controllers, the agents, the bridge)."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    target = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]["eddy-gym"]
    module, _, name = target.partition(":")
    assert getattr(importlib.import_module(module), name) is main
    heavy = ("torch", "stable_baselines3", "ray", "numba", "cv2", "baselines", "agents", "hardware_bridge")
    code = (
        "import runpy, sys\n"
        "try:\n    runpy.run_module('eddy_cli', run_name='__main__')\n"
        "except SystemExit as exc:\n    code = exc.code\n"
        f"print(code, sorted(m for m in {heavy!r} if m in sys.modules), file=sys.stderr)\n"
    )
    for argv, status in ((["--help"], 0), (["evaluate", "--help"], 0), (["field", "--at", "1,2"], 2)):
        proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
        assert proc.stderr.strip().splitlines()[-1] == f"{status} []", proc.stderr
        assert proc.stdout.startswith("usage: eddy-gym") if status == 0 else "--at (mm)" in proc.stderr


def test_the_old_module_names_still_import_with_a_deprecation_warning() -> None:
    import warnings

    for old in ("agents_commands", "sweep_command", "hardware_commands", "identify_command"):
        sys.modules.pop(f"eddy_cli.{old}", None)
        with pytest.warns(DeprecationWarning, match=f"eddy_cli.{old} is deprecated"):
            importlib.import_module(f"eddy_cli.{old}")
    cli = importlib.import_module("eddy_cli.main")
    with pytest.warns(DeprecationWarning, match="use eddy_cli.common.compile_notice"):
        assert cli._compile_notice is importlib.import_module("eddy_cli.common").compile_notice
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cli.CliError is importlib.import_module("eddy_cli.common").CliError  # not moved: no warning
