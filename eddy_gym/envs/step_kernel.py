"""Compiled per-update bookkeeping of :class:`~eddy_gym.envs.simulation.EddySimulation`.

One numba loop over the trials does what the numpy reference code does one
array call at a time: the weight drift, the camera detections (pixel noise,
outliers, dropouts), DLT triangulation, the latency buffer, the measurement
tracker, the online coil-switch detector, the lost check and the reward.
docs/benchmarks.md shows why: as numpy calls these cost ~300 us per update of
a single env, 20x the whole of Pendulum-v1.  The numpy originals stay the
reference and the bridge's code (:func:`eddy_gym.sensors.triangulate`,
:class:`eddy_gym.observation.MeasurementTracker`,
:func:`eddy_gym.metrics.switch_flags`); tests check this kernel against them.

Random numbers: per trial and update, ``4 C + 2`` uniforms (C cameras): per
camera dropout, outlier and two Box-Muller uniforms for the pixel noise, then
two for the weight drift.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["sense_and_score", "n_uniforms"]


def n_uniforms(n_cameras: int) -> int:
    """Uniform draws per trial and update."""
    return 4 * n_cameras + 2


@njit(cache=True)
def _box_muller(u1: float, u2: float) -> tuple[float, float]:
    r = math.sqrt(-2.0 * math.log(max(u1, 1e-300)))
    return r * math.cos(2.0 * math.pi * u2), r * math.sin(2.0 * math.pi * u2)


@njit(cache=True)
def triangulate_one(projections, px, seen, out):
    """DLT triangulation of one point (the algebra of :func:`eddy_gym.sensors.triangulate`)."""
    n_cam = projections.shape[0]
    ata = np.zeros((4, 4))
    n_ok = 0
    row = np.empty(4)
    for c in range(n_cam):
        if not seen[c]:
            continue
        n_ok += 1
        for which in range(2):
            norm = 0.0
            for j in range(4):
                row[j] = px[c, which] * projections[c, 2, j] - projections[c, which, j]
                norm += row[j] * row[j]
            norm = math.sqrt(norm) if norm > 0 else 1.0
            for a in range(4):
                for b in range(4):
                    ata[a, b] += row[a] * row[b] / (norm * norm)
    if n_ok < 2:
        out[:] = np.nan
        return False
    # inhomogeneous DLT (X = [x, 1]): solve the 3 x 3 normal equations by Cramer's rule
    a00, a01, a02 = ata[0, 0], ata[0, 1], ata[0, 2]
    a11, a12, a22 = ata[1, 1], ata[1, 2], ata[2, 2]
    b0, b1, b2 = -ata[0, 3], -ata[1, 3], -ata[2, 3]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0:
        out[:] = np.nan
        return False
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    out[0] = (c00 * b0 + c01 * b1 + c02 * b2) / det
    out[1] = (c01 * b0 + c11 * b1 + c12 * b2) / det
    out[2] = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return True


@njit(cache=True)
def sense_and_score(
    active, pos, t, k, max_steps, uniforms,
    weight, weight_nominal, drift_decay, drift_std,
    projections, sizes, pixel_std, dropout, outlier, outlier_std,
    latency, meas_buf, valid_buf,
    last, last_t, vel_est, age, fresh,
    hist, hist_count, cmd, prev_cmd, switch_threshold,
    radius, box_lo, box_hi, contact, lost, ref_pos,
    w_track, err_scale, err_cap, w_power, w_delta, loss_penalty, n_i2,
    reward, terminated, truncated, switch,
):  # fmt: skip
    """Update every active trial in place (see the module docstring)."""
    n_env = pos.shape[0]
    n_cam = projections.shape[0]
    n_coil = cmd.shape[1]
    w = hist.shape[1]
    px = np.empty((n_cam, 2))
    seen = np.empty(n_cam, dtype=np.bool_)
    meas = np.empty(3)
    for e in range(n_env):
        if not active[e]:
            reward[e] = 0.0
            terminated[e] = False
            truncated[e] = False
            switch[e] = False
            continue
        u = uniforms[e]
        # slow weight drift (Ornstein-Uhlenbeck)
        z, _ = _box_muller(u[4 * n_cam], u[4 * n_cam + 1])
        weight[e] = weight_nominal[e] + (weight[e] - weight_nominal[e]) * drift_decay + drift_std[e] * z
        # camera detections of the true position
        for c in range(n_cam):
            hx = projections[c, 0, 3]
            hy = projections[c, 1, 3]
            hz = projections[c, 2, 3]
            for j in range(3):
                hx += projections[c, 0, j] * pos[e, j]
                hy += projections[c, 1, j] * pos[e, j]
                hz += projections[c, 2, j] * pos[e, j]
            is_out = u[4 * c + 1] < outlier[e]
            s = outlier_std[e] if is_out else pixel_std[e]
            n1, n2 = _box_muller(u[4 * c + 2], u[4 * c + 3])
            px[c, 0] = hx / hz + s * n1
            px[c, 1] = hy / hz + s * n2
            inside = hz > 0 and 0 <= px[c, 0] < sizes[c, 0] and 0 <= px[c, 1] < sizes[c, 1]
            seen[c] = inside and u[4 * c] >= dropout[e]
        ok = triangulate_one(projections, px, seen, meas)
        # latency buffer: slot 0 is this frame, slot L is delivered now
        for slot in range(meas_buf.shape[1] - 1, 0, -1):
            for j in range(3):
                meas_buf[e, slot, j] = meas_buf[e, slot - 1, j]
            valid_buf[e, slot] = valid_buf[e, slot - 1]
        for j in range(3):
            meas_buf[e, 0, j] = meas[j]
        valid_buf[e, 0] = ok
        lat = latency[e]
        got = valid_buf[e, lat]
        # measurement tracker (as MeasurementTracker.update)
        if got:
            dt = t[e] - last_t[e]
            for j in range(3):
                m = meas_buf[e, lat, j]
                vel_est[e, j] = (m - last[e, j]) / dt if dt > 0 else 0.0
                last[e, j] = m
            last_t[e] = t[e]
        age[e] = t[e] - last_t[e]
        fresh[e] = got
        # online coil-switch detector (as metrics.switch_flags)
        flag = False
        for h in range(min(hist_count[e], w)):
            for j in range(n_coil):
                before = hist[e, h, j]
                now = cmd[e, j]
                if before * now < 0 and abs(now - before) >= switch_threshold:
                    flag = True
        for h in range(w - 1, 0, -1):
            for j in range(n_coil):
                hist[e, h, j] = hist[e, h - 1, j]
        for j in range(n_coil):
            hist[e, 0, j] = cmd[e, j]
        hist_count[e] = min(hist_count[e] + 1, w)
        switch[e] = flag
        # lost: the centre within one radius of a face
        near = contact[e]
        for j in range(3):
            if pos[e, j] - radius[e] <= box_lo[j] + 1e-12 or pos[e, j] + radius[e] >= box_hi[j] - 1e-12:
                near = True
        lost[e] = lost[e] or near
        # reward
        err = 0.0
        for j in range(3):
            d = pos[e, j] - ref_pos[e, j]
            err += d * d
        err = math.sqrt(err) / err_scale
        p2 = 0.0
        d2 = 0.0
        for j in range(n_coil):
            p2 += cmd[e, j] * cmd[e, j]
            dd = cmd[e, j] - prev_cmd[e, j]
            d2 += dd * dd
        r = -w_track * min(err, err_cap) - w_power * p2 / n_i2 - w_delta * d2 / n_i2
        if near:
            remaining = max(max_steps - k[e], 0)
            r -= loss_penalty + w_track * err_cap * remaining
        reward[e] = r
        terminated[e] = near
        truncated[e] = (k[e] >= max_steps) and not near
