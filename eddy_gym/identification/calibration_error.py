"""A calibration-error model for identification: how the force changes when each calibrated dipole
moves, tilts or changes strength.

A rig's calibration is a fit (the paper's: R^2 = 0.988), so the nominal force ``F_nom(p, I)`` is
wrong by an amount that varies with the position and the currents.  Fitting the force scale and
the weight against ``F_nom`` alone then absorbs that error into them (on the rig plant they came
out at a half and a tenth of the truth).  This module linearises the force in the calibration's
own parameters: for every dipole source, its position (3), the direction of its moment (2 tilts
about axes perpendicular to it) and its strength (1), six columns per source::

    F_true(p, I) ~ F_nom(p, I) + sum_k c_k dF/dtheta_k (p, I) sigma_k

with each coefficient ``c_k`` in units of its prior standard deviation ``sigma_k``
(:data:`PRIOR_POSITION_M`, :data:`PRIOR_DIRECTION_RAD`, :data:`PRIOR_STRENGTH`).  The
identification fits the ``c_k`` beside the plant parameters with a Gaussian prior ``c_k ~ N(0,
1)`` (ridge), which keeps the many columns from fitting noise and settles what the data cannot
tell apart (a common change of every strength is the force scale itself, so that direction is left
to the force scale).  Derivatives are central differences at 1% of each prior step (SI units).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from eddy_gym.calibration import CoilSystem
from eddy_gym.physics import dipole_field, dipole_gradient
from eddy_gym.physics.force import gradient5, induced_force

__all__ = [
    "PRIOR_POSITION_M",
    "PRIOR_DIRECTION_RAD",
    "PRIOR_STRENGTH",
    "PARAMETERS_PER_SOURCE",
    "source_force",
    "calibration_columns",
    "column_labels",
]

PRIOR_POSITION_M = 1.0e-3
"""Prior standard deviation of a dipole's position error (m), per axis."""
PRIOR_DIRECTION_RAD = math.radians(1.5)
"""Prior standard deviation of a dipole's direction error (rad), per tilt axis."""
PRIOR_STRENGTH = 0.04
"""Prior standard deviation of a dipole's relative strength error."""
PARAMETERS_PER_SOURCE = ("x", "y", "z", "tilt_u", "tilt_w", "strength")
"""The six columns of each source, in order."""
_STEP = 0.01  # finite-difference step, as a fraction of each prior standard deviation


def source_force(
    points: NDArray[np.float64],
    currents: NDArray[np.float64],
    positions: NDArray[np.float64],
    moments: NDArray[np.float64],
    source_coil: NDArray[np.int64],
    alpha: float,
) -> NDArray[np.float64]:
    """Force (N) on the nominal sphere at ``points`` (P, 3) (m) under ``currents`` (P, n) (A), for
    dipole sources at ``positions`` (S, 3) (m) with moments per ampere ``moments`` (S, 3), each
    driven by the coil ``source_coil[s]``; "correct" convention, as :meth:`CoilSystem.force`."""
    b = dipole_field(points[:, None, :], positions, moments)  # (P, S, 3)
    g = dipole_gradient(points[:, None, :], positions, moments)  # (P, S, 3, 3)
    i_src = currents[:, source_coil]  # (P, S)
    field = np.einsum("psi,ps->pi", b, i_src)
    grad = np.einsum("psij,ps->pij", g, i_src)
    return induced_force(field, gradient5(grad), alpha, "correct")


def _tilt_axes(direction: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors perpendicular to ``direction`` (3,) and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(direction, helper)
    u /= math.hypot(*u)
    return u, np.cross(direction, u)


def _perturbed(
    positions: NDArray[np.float64], moments: NDArray[np.float64], s: int, k: int, step: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Source ``s``'s parameter ``k`` moved by ``step`` prior standard deviations."""
    pos, mom = positions.copy(), moments.copy()
    if k < 3:
        pos[s, k] += step * PRIOR_POSITION_M
        return pos, mom
    strength = math.hypot(*mom[s])
    direction = mom[s] / strength
    if k < 5:
        axis = _tilt_axes(direction)[k - 3]
        angle = step * PRIOR_DIRECTION_RAD
        mom[s] = strength * (math.cos(angle) * direction + math.sin(angle) * axis)
    else:
        mom[s] = mom[s] * (1.0 + step * PRIOR_STRENGTH)
    return pos, mom


def calibration_columns(
    system: CoilSystem, points: NDArray[np.float64], currents: NDArray[np.float64], alpha: float
) -> NDArray[np.float64]:
    """dF/dc_k (N per prior standard deviation) at ``points`` (P, 3) under ``currents`` (P, n):
    (6 S, P, 3), source by source in :data:`PARAMETERS_PER_SOURCE` order."""
    positions, moments, coil = system.source_positions, system.source_moments, system.source_coil
    out = np.empty((len(PARAMETERS_PER_SOURCE) * len(positions), len(points), 3))
    j = 0
    for s in range(len(positions)):
        for k in range(len(PARAMETERS_PER_SOURCE)):
            hi = source_force(points, currents, *_perturbed(positions, moments, s, k, _STEP), coil, alpha)
            lo = source_force(points, currents, *_perturbed(positions, moments, s, k, -_STEP), coil, alpha)
            out[j] = (hi - lo) / (2.0 * _STEP)
            j += 1
    return out


def column_labels(system: CoilSystem) -> list[str]:
    """``"<coil>.<source>.<parameter>"`` for each column of :func:`calibration_columns`."""
    return [f"{c.name}.{src.name}.{k}" for c in system.coils for src in c.sources for k in PARAMETERS_PER_SOURCE]
