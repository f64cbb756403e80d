"""The allowed and forbidden imports between the packages (README, Layout), checked by import-linter."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["eddy_gym", "baselines", "agents", "hardware_bridge", "eddy_cli"]
LINT = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")


def run_lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(cwd)}
    return subprocess.run(
        [LINT, "--config", str(cwd / "pyproject.toml"), "--no-cache"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def copy_tree(dst: Path) -> Path:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.zip"))
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


def test_import_contracts_hold() -> None:
    result = run_lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "broken" in result.stdout and "0 broken" in result.stdout


@pytest.mark.parametrize(
    ("module", "bad_import", "contract"),
    [
        ("eddy_gym/physics/force.py", "import baselines", "eddy_gym is the core"),
        ("eddy_gym/calibration/system.py", "import torch", "never imports torch"),
        ("baselines/__init__.py", "import agents", "baselines depend only on eddy_gym"),
        ("hardware_bridge/__init__.py", "import baselines", "hardware_bridge runs whatever policy"),
    ],
)
def test_a_forbidden_import_breaks_a_contract(tmp_path: Path, module: str, bad_import: str, contract: str) -> None:
    tree = copy_tree(tmp_path)
    target = tree / module
    target.write_text(target.read_text() + f"\n{bad_import}  # injected by the test\n")
    result = run_lint(tree)
    assert result.returncode != 0
    broken = [line for line in result.stdout.splitlines() if line.rstrip().endswith("BROKEN")]
    assert any(contract in line for line in broken), result.stdout


def test_import_eddy_gym_pulls_in_neither_torch_nor_sb3() -> None:
    code = "import sys, eddy_gym; print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"


def test_ruff_finds_nothing() -> None:
    """The lint configuration in pyproject.toml holds for the whole tree."""
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    result = subprocess.run([ruff, "check", "--no-cache", str(ROOT)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout
