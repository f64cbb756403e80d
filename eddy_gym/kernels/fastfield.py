"""Compiled single-point field kernels for control loops (numba, ``cache=True``).

The numpy kernels of :mod:`eddy_gym.physics` are the reference and the
vectorised path; at one point per call their per-call overhead (~50 us for an
actuation matrix, docs/benchmarks.md) exceeds a controller's whole budget.
These kernels take the flat source arrays of a :class:`~eddy_gym.CoilSystem`
(positions (S, 3), moments per ampere (S, 3), coil index (S,)) and return, in
SI units:

* :func:`actuation_at`: the 8 x n actuation matrix ``[B; G5]`` per ampere;
* :func:`field_gradient_hessian_at`: per-coil B (3, n), G (3, 3, n), H (3, 3, 3, n);
* :func:`force_xyz` (scalars, inlined) and :func:`force_into`: the force at given currents, no allocation;
* :func:`force_at`: the force ``scale * G B`` at given currents (scale = alpha x convention);
* :func:`force_and_stiffness_at`: the force and ``dF/dp`` at given currents.

``tests/test_fastfield.py`` checks every one against the numpy physics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from eddy_gym.kernels.small_linalg import matvec
from eddy_gym.physics import MU0

__all__ = [
    "force_xyz",
    "force_into",
    "actuation_at",
    "field_gradient_hessian_at",
    "force_at",
    "force_and_stiffness_at",
    "SourceArrays",
    "source_arrays",
]

_C = MU0 / (4.0 * math.pi)


class SourceArrays:
    """The flat, contiguous source arrays of a coil system, as the kernels take them."""

    def __init__(self, positions: np.ndarray, moments: np.ndarray, coil: np.ndarray, n_coils: int) -> None:
        self.positions = np.ascontiguousarray(positions, dtype=np.float64)
        self.moments = np.ascontiguousarray(moments, dtype=np.float64)
        self.coil = np.ascontiguousarray(coil, dtype=np.int64)
        self.n_coils = int(n_coils)


def source_arrays(system) -> SourceArrays:
    """:class:`SourceArrays` of a :class:`~eddy_gym.CoilSystem`."""
    return SourceArrays(system.source_positions, system.source_moments, system.source_coil, system.n_coils)


@njit(cache=True, inline="always")
def _dipole_bg(rx, ry, rz, mx, my, mz):
    """Field (bx, by, bz) and G5 (gxx, gxy, gxz, gyy, gyz) of one dipole m at offset r."""
    r2 = rx * rx + ry * ry + rz * rz
    inv_r2 = 1.0 / r2
    inv_r3 = inv_r2 / math.sqrt(r2)
    inv_r5 = inv_r3 * inv_r2
    mr = mx * rx + my * ry + mz * rz
    k = 3.0 * mr * inv_r5
    c3 = 3.0 * _C * inv_r5
    q = 5.0 * mr * inv_r2
    return (
        _C * (k * rx - mx * inv_r3),
        _C * (k * ry - my * inv_r3),
        _C * (k * rz - mz * inv_r3),
        c3 * (2.0 * mx * rx + mr - q * rx * rx),
        c3 * (mx * ry + rx * my - q * rx * ry),
        c3 * (mx * rz + rx * mz - q * rx * rz),
        c3 * (2.0 * my * ry + mr - q * ry * ry),
        c3 * (my * rz + ry * mz - q * ry * rz),
    )


@njit(cache=True)
def actuation_at(p, src_pos, src_mom, src_coil, n_coils):
    """Actuation matrix (8, n) at p (3,): rows [B; G5] per ampere (T/A, T/(m A))."""
    a = np.zeros((8, n_coils))
    for s in range(src_pos.shape[0]):
        c = src_coil[s]
        bg = _dipole_bg(
            p[0] - src_pos[s, 0],
            p[1] - src_pos[s, 1],
            p[2] - src_pos[s, 2],
            src_mom[s, 0],
            src_mom[s, 1],
            src_mom[s, 2],
        )
        for row in range(8):
            a[row, c] += bg[row]
    return a


@njit(cache=True)
def field_gradient_hessian_at(p, src_pos, src_mom, src_coil, n_coils):
    """Per-coil field B (3, n), gradient G[i, j] = dB_i/dx_j (3, 3, n) and Hessian (3, 3, 3, n) per ampere."""
    b = np.zeros((3, n_coils))
    g = np.zeros((3, 3, n_coils))
    h = np.zeros((3, 3, 3, n_coils))
    r = np.empty(3)
    m = np.empty(3)
    for s in range(src_pos.shape[0]):
        c = src_coil[s]
        for i in range(3):
            r[i] = p[i] - src_pos[s, i]
            m[i] = src_mom[s, i]
        r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        inv_r2 = 1.0 / r2
        inv_r3 = inv_r2 / math.sqrt(r2)
        inv_r5 = inv_r3 * inv_r2
        inv_r7 = inv_r5 * inv_r2
        inv_r9 = inv_r7 * inv_r2
        mr = m[0] * r[0] + m[1] * r[1] + m[2] * r[2]
        for i in range(3):
            b[i, c] += _C * (3.0 * r[i] * mr * inv_r5 - m[i] * inv_r3)
            for j in range(3):
                dij = 1.0 if i == j else 0.0
                g[i, j, c] += (
                    3.0 * _C * inv_r5 * (m[i] * r[j] + r[i] * m[j] + mr * dij - 5.0 * mr * r[i] * r[j] * inv_r2)
                )
                for k in range(3):
                    dik = 1.0 if i == k else 0.0
                    djk = 1.0 if j == k else 0.0
                    t1 = (m[i] * djk + m[j] * dik + m[k] * dij) * inv_r5
                    t2 = (
                        5.0
                        * inv_r7
                        * (
                            m[i] * r[j] * r[k]
                            + m[j] * r[i] * r[k]
                            + m[k] * r[i] * r[j]
                            + mr * (dij * r[k] + dik * r[j] + djk * r[i])
                        )
                    )
                    t3 = 35.0 * mr * r[i] * r[j] * r[k] * inv_r9
                    h[i, j, k, c] += 3.0 * _C * (t1 - t2 + t3)
    return b, g, h


@njit(cache=True, inline="always")
def force_xyz(px, py, pz, src_pos, src_mom, src_coil, currents, scale):
    """The force (fx, fy, fz) (N) at (px, py, pz) (m) from sources (S, 3) driven by currents (n,) (A):
    ``scale * G B``, as scalars (inlined into its callers: no arrays in or out)."""
    bx = by = bz = 0.0
    gxx = gxy = gxz = gyy = gyz = 0.0
    for s in range(src_pos.shape[0]):
        cur = currents[src_coil[s]]
        if cur == 0.0:
            continue
        b0, b1, b2, g0, g1, g2, g3, g4 = _dipole_bg(
            px - src_pos[s, 0], py - src_pos[s, 1], pz - src_pos[s, 2],
            src_mom[s, 0] * cur, src_mom[s, 1] * cur, src_mom[s, 2] * cur,
        )  # fmt: skip
        bx += b0
        by += b1
        bz += b2
        gxx += g0
        gxy += g1
        gxz += g2
        gyy += g3
        gyz += g4
    gzz = -(gxx + gyy)
    return (
        scale * (gxx * bx + gxy * by + gxz * bz),
        scale * (gxy * bx + gyy * by + gyz * bz),
        scale * (gxz * bx + gyz * by + gzz * bz),
    )


@njit(cache=True)
def force_into(p, src_pos, src_mom, src_coil, currents, scale, out):
    """Write into ``out`` (3,) the force (N) at p (3,) from sources (S, 3) driven by currents (n,): ``scale * G B``."""
    out[0], out[1], out[2] = force_xyz(p[0], p[1], p[2], src_pos, src_mom, src_coil, currents, scale)


@njit(cache=True)
def force_at(p, src_pos, src_mom, src_coil, currents, scale):
    """Force (3,) (N) at p for currents (n,) (A): ``scale * G B``."""
    a = actuation_at(p, src_pos, src_mom, src_coil, currents.shape[0])
    bg = matvec(a, currents)
    bx, by, bz = bg[0], bg[1], bg[2]
    gxx, gxy, gxz, gyy, gyz = bg[3], bg[4], bg[5], bg[6], bg[7]
    gzz = -(gxx + gyy)
    out = np.empty(3)
    out[0] = scale * (gxx * bx + gxy * by + gxz * bz)
    out[1] = scale * (gxy * bx + gyy * by + gyz * bz)
    out[2] = scale * (gxz * bx + gyz * by + gzz * bz)
    return out


@njit(cache=True)
def force_and_stiffness_at(p, src_pos, src_mom, src_coil, currents, scale):
    """Force (3,) (N) and stiffness dF/dp (3, 3) (N/m) at p for currents (n,) (A)."""
    n = currents.shape[0]
    bc, gc, hc = field_gradient_hessian_at(p, src_pos, src_mom, src_coil, n)
    b = np.zeros(3)
    g = np.zeros((3, 3))
    h = np.zeros((3, 3, 3))
    for c in range(n):
        cur = currents[c]
        for i in range(3):
            b[i] += bc[i, c] * cur
            for j in range(3):
                g[i, j] += gc[i, j, c] * cur
                for k in range(3):
                    h[i, j, k] += hc[i, j, k, c] * cur
    f = np.zeros(3)
    kmat = np.zeros((3, 3))
    for k in range(3):
        for i in range(3):
            f[k] += scale * b[i] * g[i, k]
        for j in range(3):
            acc = 0.0
            for i in range(3):
                acc += g[i, k] * g[i, j] + b[i] * h[i, k, j]
            kmat[k, j] = scale * acc
    return f, kmat
