"""Coil systems: mpem YAML load/save/validate, actuation, bundled presets, dipole fitting."""

from __future__ import annotations

from pathlib import Path

from eddy_gym.calibration.fitting import FitResult, Measurements, fit
from eddy_gym.calibration.mpem_yaml import (
    EDDY_GYM_DEFAULTS,
    calibration_to_dict,
    load_calibration,
    parse_calibration,
    save_calibration,
)
from eddy_gym.calibration.presets import BUNDLED_SYSTEMS, five_coil_system, four_coil_system
from eddy_gym.calibration.system import Coil, CoilSystem, DipoleSource

__all__ = [
    "BUNDLED_SYSTEMS",
    "EDDY_GYM_DEFAULTS",
    "Coil",
    "CoilSystem",
    "DipoleSource",
    "FitResult",
    "Measurements",
    "calibration_to_dict",
    "fit",
    "five_coil_system",
    "four_coil_system",
    "load_calibration",
    "load_system",
    "parse_calibration",
    "save_calibration",
]


def load_system(name_or_path: str | Path | CoilSystem) -> CoilSystem:
    """A bundled system by name (``"5coil"``, ``"4coil"``) or an mpem YAML file by path.

    A :class:`CoilSystem` passes through unchanged.

    :raises ValueError: for an unknown name (the message lists the bundled ones) or a bad file
        (see :func:`load_calibration` for what is checked)
    :raises OSError: if the file exists but cannot be read (a directory, no permission)
    """
    if isinstance(name_or_path, CoilSystem):
        return name_or_path
    key = str(name_or_path)
    if key in BUNDLED_SYSTEMS:
        return BUNDLED_SYSTEMS[key]()
    path = Path(key)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        if not path.exists():
            raise FileNotFoundError(f"calibration file {key!r} does not exist")
        return load_calibration(path)
    raise ValueError(
        f"unknown coil system {key!r}: use one of the bundled systems {sorted(BUNDLED_SYSTEMS)} "
        "or the path of an mpem YAML calibration file"
    )
