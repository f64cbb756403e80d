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
(:data:`PRIOR_POSITION_M`, :data:`PRIOR_DIRECTION_RAD`, :data:`PRIOR_STRENGTH`).  Optionally three
more: the moment of a *near-field source* of the last coil, a dipole :data:`NEAR_FIELD_DEPTH_M`
outside the workspace face nearest that coil (what a point-dipole model of a large coil under the
workspace misses close to it; the rig plant's own error model), prior :data:`NEAR_FIELD_PRIOR` of
the coil's moment per component.  The
identification fits the ``c_k`` beside the plant parameters with a Gaussian prior ``c_k ~ N(0,
1)`` (ridge), which keeps the many columns from fitting noise and settles what the data cannot
tell apart (a common change of every strength is the force scale itself, so that direction is left
to the force scale, and so is any part of the error that moves with the reference: see
:mod:`eddy_gym.identification.identify`).  Derivatives are central differences at 1% of each prior step (SI units).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.calibration import CoilSystem
from eddy_gym.calibration.system import Coil, DipoleSource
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
    "corrected_system",
    "near_field_source",
    "NEAR_FIELD_DEPTH_M",
    "NEAR_FIELD_PRIOR",
]

PRIOR_POSITION_M = 1.0e-3
"""Prior standard deviation of a dipole's position error (m), per axis."""
PRIOR_DIRECTION_RAD = math.radians(1.5)
"""Prior standard deviation of a dipole's direction error (rad), per tilt axis."""
PRIOR_STRENGTH = 0.04
"""Prior standard deviation of a dipole's relative strength error."""
PARAMETERS_PER_SOURCE = ("x", "y", "z", "tilt_u", "tilt_w", "strength")
"""The six columns of each source, in order."""
NEAR_FIELD_DEPTH_M = 8e-3
"""Where the near-field source sits: this far outside the workspace face nearest the last coil (m)."""
NEAR_FIELD_PRIOR = 0.0075
"""Prior standard deviation of each near-field moment component, as a fraction of the last coil's moment."""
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


def near_field_source(system: CoilSystem) -> tuple[NDArray[np.float64], float]:
    """The near-field source's position (m) and its moment prior's scale (A m^2/A per component):
    :data:`NEAR_FIELD_DEPTH_M` outside the workspace face nearest the last coil's dipoles, and
    :data:`NEAR_FIELD_PRIOR` of that coil's moment."""
    from eddy_gym.plant.rig import last_coil_strength, near_field_position  # one rule for the plant and the fit

    if system.workspace is None:
        raise ValueError(f"system {system.name!r} has no workspace: the near-field source cannot be placed")
    last = system.source_coil == system.n_coils - 1
    position = near_field_position(system.source_positions[last], system.workspace, NEAR_FIELD_DEPTH_M)
    return position, NEAR_FIELD_PRIOR * last_coil_strength(system.source_moments, system.source_coil)


def calibration_columns(
    system: CoilSystem,
    points: NDArray[np.float64],
    currents: NDArray[np.float64],
    alpha: float,
    near_field: bool = False,
) -> NDArray[np.float64]:
    """dF/dc_k (N per prior standard deviation) at ``points`` (P, 3) under ``currents`` (P, n):
    (6 S, P, 3), source by source in :data:`PARAMETERS_PER_SOURCE` order, then (``near_field``) the
    near-field source's three moment components (6 S + 3 columns)."""
    positions, moments, coil = system.source_positions, system.source_moments, system.source_coil
    n_cols = len(PARAMETERS_PER_SOURCE) * len(positions) + (3 if near_field else 0)
    out = np.empty((n_cols, len(points), 3))
    j = 0
    for s in range(len(positions)):
        for k in range(len(PARAMETERS_PER_SOURCE)):
            hi = source_force(points, currents, *_perturbed(positions, moments, s, k, _STEP), coil, alpha)
            lo = source_force(points, currents, *_perturbed(positions, moments, s, k, -_STEP), coil, alpha)
            out[j] = (hi - lo) / (2.0 * _STEP)
            j += 1
    if near_field:
        where, scale = near_field_source(system)
        pos = np.vstack([positions, where])
        with_near = np.append(coil, system.n_coils - 1)
        for axis in range(3):
            mom = np.vstack([moments, np.zeros((1, 3))])
            mom[-1, axis] = _STEP * scale
            hi = source_force(points, currents, pos, mom, with_near, alpha)
            mom[-1, axis] = -_STEP * scale
            lo = source_force(points, currents, pos, mom, with_near, alpha)
            out[j] = (hi - lo) / (2.0 * _STEP)
            j += 1
    return out


def column_labels(system: CoilSystem, near_field: bool = False) -> list[str]:
    """``"<coil>.<source>.<parameter>"`` for each column of :func:`calibration_columns`."""
    labels = [f"{c.name}.{src.name}.{k}" for c in system.coils for src in c.sources for k in PARAMETERS_PER_SOURCE]
    if near_field:
        labels += [f"{system.coils[-1].name}.near_field.m{axis}" for axis in "xyz"]
    return labels


def corrected_system(system: CoilSystem, coefficients: ArrayLike, coupling: ArrayLike | None = None) -> CoilSystem:
    """``system`` with its dipoles moved, tilted and scaled by fitted ``coefficients`` (6 S, in prior
    standard deviations, :func:`calibration_columns` order), applied in full rather than linearised;
    ``coupling`` (n x n), if given, replaces the system's. Same name: a policy built for the original
    runs on it (for example a sim whose true field is the identified one)."""
    c = np.asarray(coefficients, dtype=float)
    k = len(PARAMETERS_PER_SOURCE)
    n_sources = sum(len(coil.sources) for coil in system.coils)
    if c.shape not in ((k * n_sources,), (k * n_sources + 3,)) or not np.all(np.isfinite(c)):
        raise ValueError(
            f"coefficients must be {k * n_sources} finite values (6 per source), or {k * n_sources + 3} with "
            f"the near-field source's, got shape {c.shape}"
        )
    coils, j = [], 0
    for coil in system.coils:
        sources = []
        for src in coil.sources:
            cs = c[j : j + k]
            j += k
            sign = 1.0 if src.coefficient >= 0 else -1.0
            m_dir = sign * src.direction  # the moment's direction
            u, w = _tilt_axes(m_dir)
            t = PRIOR_DIRECTION_RAD * np.array([cs[3], cs[4]])
            angle = math.hypot(*t)
            axis = (t[0] * u + t[1] * w) / angle if angle > 0 else u
            new_dir = math.cos(angle) * m_dir + math.sin(angle) * axis
            sources.append(
                DipoleSource(
                    name=src.name,
                    position=src.position + PRIOR_POSITION_M * cs[:3],
                    direction=sign * new_dir / math.hypot(*new_dir),
                    coefficient=src.coefficient * (1.0 + PRIOR_STRENGTH * cs[5]),
                )
            )
        coils.append(Coil(name=coil.name, sources=tuple(sources)))
    if len(c) > k * n_sources:  # the near-field source joins the last coil
        where, scale = near_field_source(system)
        moment = scale * c[k * n_sources :]
        strength = math.hypot(*moment)
        if strength > 0:
            first = system.coils[-1].sources[0]
            index = int(np.argmax(system.source_coil == system.n_coils - 1))
            # the system's moments carry its current convention; a source's coefficient does not
            convention = math.hypot(*system.source_moments[index]) / math.hypot(*first.moment)
            b1 = strength / convention * abs(first.coefficient) / math.hypot(*first.moment)
            near = DipoleSource(name="near_field", position=where, direction=moment / strength, coefficient=b1)
            coils[-1] = Coil(name=coils[-1].name, sources=(*coils[-1].sources, near))
    if coupling is None:
        return dataclasses.replace(system, coils=tuple(coils))
    return dataclasses.replace(system, coils=tuple(coils), coupling=np.asarray(coupling, dtype=float))
