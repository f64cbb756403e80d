"""Compiled inner loop of the plant: magnetic force on N spheres and one RK4 control period.

Compiled with numba (``cache=True``), like the field kernels of :mod:`eddy_gym.kernels`, the
env's step stages (:mod:`eddy_gym.envs.stages`) and the controller's kernels in ``baselines``;
docs/benchmarks.md shows why: the plant needs 9 force evaluations per
control step (two RK4 substeps of four, and the end state's), and numpy's per-call overhead made one evaluation of a single
sphere cost ~20 us, which alone exceeds the single-env step budget.  Both the
single and the batched environment call :func:`advance` from the step driver of
:mod:`eddy_gym.envs.stages` (N = 1 and N >= 1): one code path.  ``tests/test_plant.py`` checks them against
:meth:`eddy_gym.CoilSystem.force`.

Units: m, s, A, N, kg.  The force is ``scale * G B`` with ``scale = alpha *
convention factor * force scale`` (see :mod:`eddy_gym.physics.force`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from eddy_gym.kernels.fastfield import force_into as _force_one
from eddy_gym.kernels.fastfield import force_xyz
from eddy_gym.plant.actuators import current_from

__all__ = ["magnetic_force", "advance"]


@njit(cache=True)
def magnetic_force(positions, src_pos, src_mom, src_coil, currents, scale):
    """Force (N, 3) on N spheres: positions (N, 3), per-env sources (N, S, 3), currents (N, n), scale (N,)."""
    n = positions.shape[0]
    out = np.empty((n, 3))
    for e in range(n):
        _force_one(positions[e], src_pos[e], src_mom[e], src_coil, currents[e], scale[e], out[e])
    return out


@njit(cache=True)
def _accel(
    px, py, pz, vx, vy, vz, cur, src_pos, src_mom, src_coil, weight, scale, radius, mass, drag_scale, mu, rho, flow
):  # pragma: no cover - compiled
    """Acceleration (ax, ay, az) (m/s^2) at position p (m) and velocity v (m/s), coil currents
    ``cur`` (A): (F_mag + weight + drag) / mass, Schiller-Naumann drag on the velocity relative to
    the water flowing at ``flow`` (3, m/s); weight (N), radius (m), mass (kg), mu (Pa s), rho (kg/m^3)."""
    fx, fy, fz = force_xyz(px, py, pz, src_pos, src_mom, src_coil, cur, scale)
    rx, ry, rz = vx - flow[0], vy - flow[1], vz - flow[2]
    speed = math.sqrt(rx * rx + ry * ry + rz * rz)
    re = rho * speed * 2.0 * radius / mu
    c = drag_scale * 6.0 * math.pi * mu * radius * (1.0 + 0.15 * re**0.687)
    return (fx - c * rx) / mass, (fy - c * ry) / mass, (fz - weight - c * rz) / mass


@njit(cache=True, inline="always")
def _wall(p, v, lo, hi):  # pragma: no cover - compiled
    """Position and velocity on one axis after the hard walls at [lo, hi] (m), and whether it touched one."""
    if p <= lo:
        return lo, (0.0 if v < 0.0 else v), True
    if p >= hi:
        return hi, (0.0 if v > 0.0 else v), True
    return p, v, False


@njit(cache=True)
def advance(e, plant, episode, const, work):  # pragma: no cover - compiled
    """Advance trial ``e`` over one control period ``const.dt`` with ``const.n_sub`` RK4 steps.

    The coil currents follow the exact lag/slew solution toward ``plant[e].target``
    (evaluated at each RK stage time); position and velocity use classical RK4.
    Hard walls: the centre is kept within [box_lo + radius, box_hi - radius] and
    the velocity into a wall is removed.  Updates ``pos``, ``vel``, ``cur``,
    ``force`` (the magnetic force at the end state) and ``contact`` in place.
    ``work`` is scratch space, at least (4, n_coils), reused across calls.

    The state is held in scalars, not arrays: in arrays it ran at half the speed (the same numbers).
    """
    c = const[0]
    pl = plant[e]
    ep = episode[e]
    n_coil = pl.cur.shape[0]
    h = c.dt / c.n_sub
    i0, c_start, c_half, c_end = work[0, :n_coil], work[1, :n_coil], work[2, :n_coil], work[3, :n_coil]
    for j in range(n_coil):
        i0[j] = pl.cur[j]
        c_start[j] = pl.cur[j]
    sc, sp, sm, flow = c.src_coil, ep.src_pos, ep.src_mom, pl.flow
    weight, scale, radius, mass, drag, mu, rho = pl.weight, ep.scale, ep.radius, ep.mass, ep.drag_scale, c.mu, c.rho
    lag, slew = ep.lag, ep.slew
    p0, p1, p2 = pl.pos[0], pl.pos[1], pl.pos[2]
    v0, v1, v2 = pl.vel[0], pl.vel[1], pl.vel[2]
    contact = False
    for k in range(c.n_sub):
        t0 = k * h
        t_half, t_end = t0 + 0.5 * h, t0 + h
        decay_half, decay_end = math.exp(-t_half / lag), math.exp(-t_end / lag)  # one per time, not per coil
        for j in range(n_coil):
            c_half[j] = current_from(i0[j], pl.target[j], lag, slew, t_half, decay_half)
            c_end[j] = current_from(i0[j], pl.target[j], lag, slew, t_end, decay_end)
        a1x, a1y, a1z = _accel(
            p0, p1, p2, v0, v1, v2, c_start, sp, sm, sc, weight, scale, radius, mass, drag, mu, rho, flow
        )
        w2x, w2y, w2z = v0 + 0.5 * h * a1x, v1 + 0.5 * h * a1y, v2 + 0.5 * h * a1z
        a2x, a2y, a2z = _accel(
            p0 + 0.5 * h * v0, p1 + 0.5 * h * v1, p2 + 0.5 * h * v2, w2x, w2y, w2z,
            c_half, sp, sm, sc, weight, scale, radius, mass, drag, mu, rho, flow,
        )  # fmt: skip
        w3x, w3y, w3z = v0 + 0.5 * h * a2x, v1 + 0.5 * h * a2y, v2 + 0.5 * h * a2z
        a3x, a3y, a3z = _accel(
            p0 + 0.5 * h * w2x, p1 + 0.5 * h * w2y, p2 + 0.5 * h * w2z, w3x, w3y, w3z,
            c_half, sp, sm, sc, weight, scale, radius, mass, drag, mu, rho, flow,
        )  # fmt: skip
        w4x, w4y, w4z = v0 + h * a3x, v1 + h * a3y, v2 + h * a3z
        a4x, a4y, a4z = _accel(
            p0 + h * w3x, p1 + h * w3y, p2 + h * w3z, w4x, w4y, w4z,
            c_end, sp, sm, sc, weight, scale, radius, mass, drag, mu, rho, flow,
        )  # fmt: skip
        p0 += h / 6.0 * (v0 + 2.0 * w2x + 2.0 * w3x + w4x)
        p1 += h / 6.0 * (v1 + 2.0 * w2y + 2.0 * w3y + w4y)
        p2 += h / 6.0 * (v2 + 2.0 * w2z + 2.0 * w3z + w4z)
        v0 += h / 6.0 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
        v1 += h / 6.0 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
        v2 += h / 6.0 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z)
        p0, v0, hit0 = _wall(p0, v0, c.box_lo[0] + radius, c.box_hi[0] - radius)
        p1, v1, hit1 = _wall(p1, v1, c.box_lo[1] + radius, c.box_hi[1] - radius)
        p2, v2, hit2 = _wall(p2, v2, c.box_lo[2] + radius, c.box_hi[2] - radius)
        contact = contact or hit0 or hit1 or hit2
        for j in range(n_coil):
            c_start[j] = c_end[j]
    for j in range(n_coil):
        pl.cur[j] = c_start[j]
    pl.pos[0], pl.pos[1], pl.pos[2] = p0, p1, p2
    pl.vel[0], pl.vel[1], pl.vel[2] = v0, v1, v2
    pl.contact = contact
    pl.force[0], pl.force[1], pl.force[2] = force_xyz(p0, p1, p2, sp, sm, sc, c_start, scale)
