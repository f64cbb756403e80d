"""Time-averaged force on an induced dipole and its Jacobians.

For a sphere of coefficient ``alpha = Re(g)/2`` in a field of peak amplitude
``B`` (in-phase AC drive), the cycle-averaged force is

    F = s * alpha * [B]_f G5 = s * (alpha / 2) grad |B|^2,

with ``s = 1`` (``convention="correct"``, the default) or ``s = 2``
(``convention="paper"``, the paper's force equation, which uses -m.B instead of
-m.B/2 for the induced dipole's energy; see docs/physics.md).  The paper's
formula is exact for RMS amplitudes (``alpha grad |B_rms|^2 = 2 alpha [B_rms]_f G5_rms``,
since ``|B|^2 = 2 |B_rms|^2``); the factor 2 appears only because we use peak amplitudes.

``[B]_f`` is the paper's 3 x 5 force packing and ``G5 = [dBx/dx, dBx/dy,
dBx/dz, dBy/dy, dBy/dz]`` the five independent gradient terms.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ForceConvention",
    "FORCE_CONVENTIONS",
    "convention_factor",
    "force_matrix",
    "gradient5",
    "gradient_from5",
    "induced_force",
    "force_jacobian_position",
]

ForceConvention = Literal["correct", "paper"]
FORCE_CONVENTIONS: dict[str, float] = {"correct": 1.0, "paper": 2.0}


def convention_factor(convention: str) -> float:
    """Multiplier of ``alpha [B]_f G5`` for a force convention name."""
    try:
        return FORCE_CONVENTIONS[convention]
    except KeyError:
        raise ValueError(
            f"unknown force convention {convention!r}; choose one of {sorted(FORCE_CONVENTIONS)}"
        ) from None


def force_matrix(field: ArrayLike) -> NDArray[np.float64]:
    """The paper's force packing ``[B]_f`` (T), shape (..., 3, 5) for B of shape (..., 3).

    ``[B]_f @ G5`` equals ``G @ B = grad(|B|^2) / 2`` for a curl- and
    divergence-free field with full gradient G.

    >>> force_matrix([1.0, 2.0, 3.0])
    array([[ 1.,  2.,  3.,  0.,  0.],
           [ 0.,  1.,  0.,  2.,  3.],
           [-3.,  0.,  1., -3.,  2.]])
    """
    b = np.asarray(field, dtype=float)
    if b.shape[-1:] != (3,):
        raise ValueError(f"field must have shape (..., 3), got {b.shape}")
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    zero = np.zeros_like(bx)
    rows = (
        (bx, by, bz, zero, zero),
        (zero, bx, zero, by, bz),
        (-bz, zero, bx, -bz, by),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def gradient5(gradient: ArrayLike) -> NDArray[np.float64]:
    """Pack a full gradient ``G[..., i, j] = dB_i/dx_j`` (..., 3, 3) into G5 (..., 5)."""
    g = np.asarray(gradient, dtype=float)
    return np.stack([g[..., 0, 0], g[..., 0, 1], g[..., 0, 2], g[..., 1, 1], g[..., 1, 2]], axis=-1)


def gradient_from5(g5: ArrayLike) -> NDArray[np.float64]:
    """Unpack G5 (..., 5) into the symmetric, traceless full gradient (..., 3, 3)."""
    g = np.asarray(g5, dtype=float)
    xx, xy, xz, yy, yz = (g[..., k] for k in range(5))
    zz = -(xx + yy)
    return np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], axis=-2)


def induced_force(field: ArrayLike, g5: ArrayLike, alpha: float, convention: str = "correct") -> NDArray[np.float64]:
    """Cycle-averaged force on an induced dipole (N), shape (..., 3).

    :param field: peak field B, shape (..., 3) (T)
    :param g5: peak gradient G5, shape (..., 5) (T/m)
    :param alpha: sphere coefficient Re(g)/2 (A m^2/T), negative for conductors
    :param convention: ``"correct"`` (alpha [B]_f G5) or ``"paper"`` (2 alpha [B]_f G5)
    """
    scale = convention_factor(convention) * alpha
    return scale * np.einsum("...ij,...j->...i", force_matrix(field), np.asarray(g5, dtype=float))


def force_jacobian_position(
    field: ArrayLike, gradient: ArrayLike, hessian: ArrayLike, alpha: float, convention: str = "correct"
) -> NDArray[np.float64]:
    """Force stiffness ``dF_k / dp_l`` (N/m), shape (..., 3, 3), symmetric.

    ``F = s alpha sum_i B_i grad B_i``, so ``dF/dp = s alpha (G^T G + sum_i B_i H_i)``.

    :param field: B (..., 3) (T)
    :param gradient: full gradient G[..., i, j] = dB_i/dx_j (..., 3, 3) (T/m)
    :param hessian: H[..., i, j, k] = d2B_i/dx_j dx_k (..., 3, 3, 3) (T/m^2)
    """
    b = np.asarray(field, dtype=float)
    g = np.asarray(gradient, dtype=float)
    h = np.asarray(hessian, dtype=float)
    scale = convention_factor(convention) * alpha
    return scale * (np.einsum("...ik,...il->...kl", g, g) + np.einsum("...i,...ikl->...kl", b, h))
