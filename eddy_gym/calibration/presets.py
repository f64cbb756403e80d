"""The bundled coil systems, ``"5coil"`` and ``"4coil"``: plausible stand-ins.

**These are not the vendor's calibrations.**  The paper's five-coil array
(CisLunar MCEPC-STEER5x120-100) and the earlier four-coil array are not
public; these systems reproduce their published layout (coils 1-4 around the
workspace, coil 5 beneath it), workspace (5 x 5 x 5 cm), current limit
(+-100 A peak) and frequency (14.5 kHz), with one dipole per coil whose
strength gives forces of the order the paper reports (fractions of a mN).
docs/calibration.md documents the geometry.  Load your own mpem file with
:func:`eddy_gym.load_system` to use a real calibration.

Frames: 5-coil origin at the centre of the workspace floor, z up, workspace
x, y in [-25, 25] mm, z in [0, 50] mm.  4-coil: same x, y, z in [32, 82] mm.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from eddy_gym.calibration.system import Coil, CoilSystem, DipoleSource
from eddy_gym.physics import MU0

__all__ = ["BUNDLED_SYSTEMS", "five_coil_system", "four_coil_system", "MOMENT_PER_AMPERE"]

MOMENT_PER_AMPERE = 0.035
"""Dipole moment of each bundled coil per peak ampere (A m^2/A)."""


def _coil(name: str, position_mm: tuple[float, float, float], target_mm: tuple[float, float, float]) -> Coil:
    """A one-dipole coil at ``position_mm`` pointing at ``target_mm`` (both mm)."""
    p = np.asarray(position_mm, dtype=float) * 1e-3
    d = np.asarray(target_mm, dtype=float) * 1e-3 - p
    d /= math.hypot(*d)  # not np.linalg.norm: a vector's norm is a BLAS call, its last bit kernel-dependent
    b1 = MU0 * MOMENT_PER_AMPERE / (4.0 * np.pi)
    return Coil(name=name, sources=(DipoleSource(name="Src_0", position=p, direction=d, coefficient=b1),))


def five_coil_system() -> CoilSystem:
    """Five-coil stand-in: coils 1-4 at (+-75, 0, 10) and (0, +-75, 10) mm aiming at the
    workspace centre (0, 0, 25) mm, coil 5 at (0, 0, -45) mm pointing +z."""
    centre = (0.0, 0.0, 25.0)
    coils = (
        _coil("Coil_1", (75.0, 0.0, 10.0), centre),
        _coil("Coil_2", (0.0, 75.0, 10.0), centre),
        _coil("Coil_3", (-75.0, 0.0, 10.0), centre),
        _coil("Coil_4", (0.0, -75.0, 10.0), centre),
        _coil("Coil_5", (0.0, 0.0, -45.0), (0.0, 0.0, 0.0)),
    )
    return CoilSystem(
        name="eddy-gym 5-coil stand-in (not a vendor calibration)",
        coils=coils,
        workspace=np.array([[-25.0, 25.0], [-25.0, 25.0], [0.0, 50.0]]) * 1e-3,
    )


def four_coil_system() -> CoilSystem:
    """Four-coil stand-in with broken symmetry (a symmetric ring has no open-loop
    stable point at its centre): coils 1, 3 at (+-70, 0, 27) mm and 2, 4 at
    (0, +-70, 52) mm, all aiming at the workspace centre (0, 0, 57) mm."""
    centre = (0.0, 0.0, 57.0)
    coils = (
        _coil("Coil_1", (70.0, 0.0, 27.0), centre),
        _coil("Coil_2", (0.0, 70.0, 52.0), centre),
        _coil("Coil_3", (-70.0, 0.0, 27.0), centre),
        _coil("Coil_4", (0.0, -70.0, 52.0), centre),
    )
    return CoilSystem(
        name="eddy-gym 4-coil stand-in (not a vendor calibration)",
        coils=coils,
        workspace=np.array([[-25.0, 25.0], [-25.0, 25.0], [32.0, 82.0]]) * 1e-3,
    )


BUNDLED_SYSTEMS: dict[str, Callable[[], CoilSystem]] = {
    "5coil": five_coil_system,
    "4coil": four_coil_system,
}
