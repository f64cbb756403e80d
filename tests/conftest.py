"""Shared fixtures: bundled systems, the paper's sphere, the real calibration files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import eddy_gym
from eddy_gym.physics import sphere_alpha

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
