"""Point-dipole field, field gradient and field Hessian: pure, vectorised kernels.

Every kernel takes observation ``points`` and source ``positions`` and
``moments`` whose leading dimensions broadcast against each other, and returns
one value per broadcast (point, source) pair; summing over sources is the
caller's job.  SI units throughout: positions in m, moments in A m^2, fields in
T, gradients in T/m, Hessians in T/m^2.  At a point that coincides with a
source the field is undefined and the kernels return NaN there.

With ``r = p - p_s``, ``C = mu0 / (4 pi)``:

* field     ``B_i = C (3 r_i (m.r) / r^5 - m_i / r^3)``
* gradient  ``dB_i/dx_j = 3 C [m_i r_j + r_i m_j + (m.r) delta_ij - 5 (m.r) r_i r_j / r^2] / r^5``
* Hessian   ``d2B_i/dx_j dx_k``, fully symmetric in (i, j, k), see :func:`dipole_hessian`.

The gradient carries the moment's magnitude |m| (the paper's point-dipole gradient formula uses unit
vectors and drops it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.physics.sphere import MU0

__all__ = ["dipole_field", "dipole_gradient", "dipole_hessian"]

_C = MU0 / (4.0 * np.pi)


def _prepare(
    points: ArrayLike, positions: ArrayLike, moments: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Relative vectors r, broadcast moments m, |r|^2 and m.r (NaN where r = 0)."""
    r = np.asarray(points, dtype=float) - np.asarray(positions, dtype=float)
    m = np.asarray(moments, dtype=float)
    r, m = np.broadcast_arrays(r, m)
    if r.shape[-1] != 3:
        raise ValueError(f"points, positions and moments must end in a 3-vector, got shape {r.shape}")
    r2 = np.einsum("...i,...i->...", r, r)
    r2 = np.where(r2 > 0.0, r2, np.nan)
    mr = np.einsum("...i,...i->...", m, r)
    return r, m, r2, mr


def dipole_field(points: ArrayLike, positions: ArrayLike, moments: ArrayLike) -> NDArray[np.float64]:
    """Magnetic flux density of point dipoles (T).

    :param points: observation points, shape (..., 3) (m)
    :param positions: dipole positions, shape broadcastable to (..., 3) (m)
    :param moments: dipole moments, shape broadcastable to (..., 3) (A m^2)
    :return: B, shape (..., 3) (T)

    On the axis of a 1 A m^2 dipole at 0.1 m: ``B = 2 C m / r^3 = 2e-4 T``.

    >>> b = dipole_field([0, 0, 0.1], [0, 0, 0], [0, 0, 1.0])
    >>> [round(float(v), 7) for v in b]
    [0.0, 0.0, 0.0002]
    """
    r, m, r2, mr = _prepare(points, positions, moments)
    inv_r3 = r2**-1.5
    return _C * (3.0 * r * (mr / r2 * inv_r3)[..., None] - m * inv_r3[..., None])


def dipole_gradient(points: ArrayLike, positions: ArrayLike, moments: ArrayLike) -> NDArray[np.float64]:
    """Field gradient ``G[..., i, j] = dB_i / dx_j`` of point dipoles (T/m).

    Symmetric and traceless away from the source (curl- and divergence-free field).

    :param points: observation points, shape (..., 3) (m)
    :param positions: dipole positions, broadcastable (m)
    :param moments: dipole moments, broadcastable (A m^2)
    :return: shape (..., 3, 3) (T/m)
    """
    r, m, r2, mr = _prepare(points, positions, moments)
    inv_r5 = r2**-2.5
    eye = np.eye(3)
    rm = r[..., :, None] * m[..., None, :]
    rr = r[..., :, None] * r[..., None, :]
    bracket = rm + np.swapaxes(rm, -1, -2) + mr[..., None, None] * eye - 5.0 * (mr / r2)[..., None, None] * rr
    return 3.0 * _C * inv_r5[..., None, None] * bracket


def dipole_hessian(points: ArrayLike, positions: ArrayLike, moments: ArrayLike) -> NDArray[np.float64]:
    """Second derivatives ``H[..., i, j, k] = d^2 B_i / dx_j dx_k`` of point dipoles (T/m^2).

    Differentiating the gradient once more gives, with ``s = m.r``,

    ``H_ijk = 3 C [ (m_i d_jk + m_j d_ik + m_k d_ij) / r^5
    - 5 (m_i r_j r_k + m_j r_i r_k + m_k r_i r_j + s (d_ij r_k + d_ik r_j + d_jk r_i)) / r^7
    + 35 s r_i r_j r_k / r^9 ]``,

    fully symmetric in (i, j, k) and traceless over any pair.

    :return: shape (..., 3, 3, 3) (T/m^2)
    """
    r, m, r2, mr = _prepare(points, positions, moments)
    eye = np.eye(3)
    inv_r5 = r2**-2.5
    inv_r7 = inv_r5 / r2
    inv_r9 = inv_r7 / r2

    def sym3(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """a_i b_jk + a_j b_ik + a_k b_ij for a vector a and a symmetric matrix b."""
        return (
            a[..., :, None, None] * b[..., None, :, :]
            + a[..., None, :, None] * b[..., :, None, :]
            + a[..., None, None, :] * b[..., :, :, None]
        )

    eye_b = np.broadcast_to(eye, r.shape[:-1] + (3, 3))
    rr = r[..., :, None] * r[..., None, :]
    rrr = rr[..., :, :, None] * r[..., None, None, :]
    term1 = sym3(m, eye_b) * inv_r5[..., None, None, None]
    term2 = (sym3(m, rr) + mr[..., None, None, None] * sym3(r, eye_b)) * (5.0 * inv_r7)[..., None, None, None]
    term3 = 35.0 * (mr * inv_r9)[..., None, None, None] * rrr
    return 3.0 * _C * (term1 - term2 + term3)
