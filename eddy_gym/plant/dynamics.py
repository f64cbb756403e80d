"""Compiled inner loop of the plant: magnetic force on N spheres and one RK4 control period.

Compiled with numba (``cache=True``), like the field kernels of :mod:`eddy_gym.kernels`, the
env's step stages (:mod:`eddy_gym.envs.stages`) and the controller's kernels in ``baselines``;
docs/benchmarks.md shows why: the plant needs 4-8 force evaluations per
control step, and numpy's per-call overhead made one evaluation of a single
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
from eddy_gym.plant.actuators import current_at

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
def _accel(p, v, cur, src_pos, src_mom, src_coil, par, fbuf, out):  # pragma: no cover - compiled
    """Acceleration (m/s^2): (F_mag + weight + drag) / mass, Schiller-Naumann drag on the velocity
    relative to the water.

    ``par`` = [weight (N), force scale, radius (m), mass (kg), drag scale, mu (Pa s), rho (kg/m^3),
    the water's flow velocity (3, m/s)].
    """
    weight, scale, radius, mass, drag_scale, mu, rho = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    _force_one(p, src_pos, src_mom, src_coil, cur, scale, fbuf)
    rx, ry, rz = v[0] - par[7], v[1] - par[8], v[2] - par[9]
    speed = math.sqrt(rx * rx + ry * ry + rz * rz)
    re = rho * speed * 2.0 * radius / mu
    c = drag_scale * 6.0 * math.pi * mu * radius * (1.0 + 0.15 * re**0.687)
    out[0] = (fbuf[0] - c * rx) / mass
    out[1] = (fbuf[1] - c * ry) / mass
    out[2] = (fbuf[2] - weight - c * rz) / mass


@njit(cache=True)
def advance(e, plant, episode, const, work):  # pragma: no cover - compiled
    """Advance trial ``e`` over one control period ``const.dt`` with ``const.n_sub`` RK4 steps.

    The coil currents follow the exact lag/slew solution toward ``plant[e].target``
    (evaluated at each RK stage time); position and velocity use classical RK4.
    Hard walls: the centre is kept within [box_lo + radius, box_hi - radius] and
    the velocity into a wall is removed.  Updates ``pos``, ``vel``, ``cur``,
    ``force`` (the magnetic force at the end state) and ``contact`` in place.
    ``work`` is scratch space, at least (14, max(10, n_coils)), reused across calls.
    """
    c = const[0]
    pl = plant[e]
    ep = episode[e]
    n_coil = pl.cur.shape[0]
    h = c.dt / c.n_sub
    fbuf, k1, k2, k3, k4 = work[0, :3], work[1, :3], work[2, :3], work[3, :3], work[4, :3]
    kv2, kv3, kv4, ptmp = work[5, :3], work[6, :3], work[7, :3], work[8, :3]
    i0, c_start, c_half, c_end = work[9, :n_coil], work[10, :n_coil], work[11, :n_coil], work[12, :n_coil]
    for j in range(n_coil):
        i0[j] = pl.cur[j]
        c_start[j] = pl.cur[j]
    pl.contact = False
    p = pl.pos
    v = pl.vel
    src_coil, re_ = c.src_coil, ep.radius
    sp, sm = ep.src_pos, ep.src_mom
    par = work[13, :10]
    par[0], par[1], par[2], par[3] = pl.weight, ep.scale, ep.radius, ep.mass
    par[4], par[5], par[6] = ep.drag_scale, c.mu, c.rho
    par[7], par[8], par[9] = pl.flow[0], pl.flow[1], pl.flow[2]
    for k in range(c.n_sub):
        t0 = k * h
        for j in range(n_coil):
            c_half[j] = current_at(i0[j], pl.target[j], ep.lag, ep.slew, t0 + 0.5 * h)
            c_end[j] = current_at(i0[j], pl.target[j], ep.lag, ep.slew, t0 + h)
        for d in range(3):  # the state as plain arrays: _accel then has one signature, compiled once
            ptmp[d] = p[d]
            kv2[d] = v[d]
        _accel(ptmp, kv2, c_start, sp, sm, src_coil, par, fbuf, k1)
        for d in range(3):
            ptmp[d] = p[d] + 0.5 * h * v[d]
            kv2[d] = v[d] + 0.5 * h * k1[d]
        _accel(ptmp, kv2, c_half, sp, sm, src_coil, par, fbuf, k2)
        for d in range(3):
            ptmp[d] = p[d] + 0.5 * h * kv2[d]
            kv3[d] = v[d] + 0.5 * h * k2[d]
        _accel(ptmp, kv3, c_half, sp, sm, src_coil, par, fbuf, k3)
        for d in range(3):
            ptmp[d] = p[d] + h * kv3[d]
            kv4[d] = v[d] + h * k3[d]
        _accel(ptmp, kv4, c_end, sp, sm, src_coil, par, fbuf, k4)
        for d in range(3):
            p[d] += h / 6.0 * (v[d] + 2.0 * kv2[d] + 2.0 * kv3[d] + kv4[d])
            v[d] += h / 6.0 * (k1[d] + 2.0 * k2[d] + 2.0 * k3[d] + k4[d])
            lo = c.box_lo[d] + re_
            hi = c.box_hi[d] - re_
            if p[d] <= lo:
                p[d] = lo
                pl.contact = True
                if v[d] < 0.0:
                    v[d] = 0.0
            elif p[d] >= hi:
                p[d] = hi
                pl.contact = True
                if v[d] > 0.0:
                    v[d] = 0.0
        for j in range(n_coil):
            c_start[j] = c_end[j]
    for j in range(n_coil):
        pl.cur[j] = c_start[j]
    for d in range(3):
        ptmp[d] = p[d]
    _force_one(ptmp, sp, sm, src_coil, c_start, ep.scale, fbuf)
    for d in range(3):
        pl.force[d] = fbuf[d]
