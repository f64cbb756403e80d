"""Shared fixtures: bundled systems, the paper's sphere, the real calibration files."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import eddy_gym
from eddy_gym.physics import sphere_alpha

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"
CALIBRATIONS = DATA / "calibrations"
REAL_CALIBRATIONS = {
    "OctoMag": CALIBRATIONS / "OctoMag_Calibration.yaml",
    "Navion": CALIBRATIONS / "Navion_2_Calibration_24-02-2020.yaml",
    "CardioMag": CALIBRATIONS / "C_Mag_Calibration_06-25-2015.yaml",
}


@pytest.fixture(scope="session")
def alpha() -> float:
    """The paper's sample: 10 mm aluminium sphere at 14.5 kHz (A m^2/T)."""
    return float(sphere_alpha(0.01, 3.5e7, 14.5e3))


@pytest.fixture(scope="session", params=["5coil", "4coil"])
def bundled(request: pytest.FixtureRequest) -> eddy_gym.CoilSystem:
    return eddy_gym.load_system(request.param)


@pytest.fixture(scope="session")
def five_coil() -> eddy_gym.CoilSystem:
    return eddy_gym.load_system("5coil")


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


WARMUP_STAMP = "eddy_gym_warmup.sha256"
"""Written beside the stage kernels' cache after a warm-up: the kernel-sources hash it compiled."""


def _warmup_stamp() -> tuple[Path, str]:
    """The warm-up stamp's path and the hash it must hold to be current (the kernel cache's own stamp)."""
    from eddy_gym.envs import stages
    from eddy_gym.kernels.cache import STAMP_NAME, _cache_dir

    folder = _cache_dir(Path(stages.__file__).resolve())
    try:
        digest = (folder / STAMP_NAME).read_text(encoding="utf-8").strip()
    except OSError:
        digest = ""
    return folder / WARMUP_STAMP, digest


def _warmed_up() -> bool:
    stamp, digest = _warmup_stamp()
    try:
        return bool(digest) and stamp.read_text(encoding="utf-8").strip() == digest
    except OSError:
        return False


def pytest_sessionstart(session: pytest.Session) -> None:
    """For the whole suite with parallel workers, compile each kernel once, in two processes side by
    side (:mod:`tests.kernel_warmup`), before the workers start (each would compile them all),
    unless a warm-up already ran for the kernels' current sources (:data:`WARMUP_STAMP`; the kernel
    cache drops compiled kernels when any source changes).  ``EDDY_GYM_TEST_WARMUP=0`` skips it; a
    failed warm-up only costs the time it took."""
    config = session.config
    workers = getattr(config.option, "numprocesses", None)
    if hasattr(config, "workerinput") or not workers or os.environ.get("EDDY_GYM_TEST_WARMUP") == "0":
        return
    whole_suite = config.args_source == pytest.Config.ArgsSource.TESTPATHS or [
        Path(a).resolve() for a in config.args
    ] == [ROOT / "tests"]
    opt = config.option
    selected = opt.collectonly or opt.keyword or opt.markexpr or getattr(opt, "lf", False)
    if not whole_suite or selected or _warmed_up():  # a few tests compile only what they use
        return
    from tests.kernel_warmup import GROUPS

    t0 = time.monotonic()
    procs = [
        subprocess.Popen([sys.executable, "-m", "tests.kernel_warmup", g], cwd=ROOT, stdout=subprocess.DEVNULL)
        for g in GROUPS
    ]
    finished: dict[str, str] = {}
    while len(finished) < len(procs) and time.monotonic() - t0 < 900:
        for group, proc in zip(GROUPS, procs):
            if group not in finished and proc.poll() is not None:
                finished[group] = f"{group} {time.monotonic() - t0:.0f} s (exit {proc.returncode})"
        time.sleep(0.5)
    for group, proc in zip(GROUPS, procs):
        if group not in finished:
            proc.kill()
            finished[group] = f"{group} stopped at 900 s"
    done = [finished[g] for g in GROUPS]
    if all(f.endswith("(exit 0)") for f in done):
        stamp, digest = _warmup_stamp()
        try:
            stamp.write_text(digest + "\n", encoding="utf-8")
        except OSError:
            pass
    print(f"\nkernel warm-up, each group in its own process: {', '.join(done)}", file=sys.stderr)
