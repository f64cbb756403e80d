"""The compiled stages of one control update, and the driver that calls them in order.

One update of trial ``e`` (:func:`step`):

1. :func:`mix_targets`: the commanded currents through the coil coupling, saturated;
2. :func:`eddy_gym.plant.dynamics.advance`: the plant over one control period (RK4, exact lag);
3. :func:`drift_weight`: the true weight's slow drift (Ornstein-Uhlenbeck);
4. :func:`detect`: the cameras see the new position (noise, outliers, dropouts) and
   the detections are triangulated (DLT);
5. :func:`delay`: the latency delay line delivers the frame captured ``latency_frames`` updates ago;
6. :func:`track`: the measurement tracker (last valid position, velocity, age);
7. :func:`detect_switch`: the online coil-switch detector;
8. :func:`check_lost` and :func:`score`: the lost check and the reward;
9. the observation row (:func:`eddy_gym.observation.fill_observation_row`).

Each stage is a small compiled function of the trial index and the named
state groups of :mod:`eddy_gym.envs.state`; each has a numpy reference the
tests compare it with (:func:`eddy_gym.sensing.cameras.simulate_detections` and
:func:`~eddy_gym.sensing.cameras.triangulate`, :class:`eddy_gym.observation.MeasurementTracker`,
:func:`eddy_gym.tasks.metrics.switch_flags`, :meth:`eddy_gym.envs.simulation.RewardWeights.reward`).
docs/benchmarks.md shows why they are compiled: as numpy calls this
bookkeeping cost ~300 us per update of a single env, 20x the whole of Pendulum-v1.

Random numbers: per trial and update, ``4 C + 2`` uniforms (C cameras): per
camera dropout, outlier and two Box-Muller uniforms for the pixel noise, then
two for the weight drift.  The rig plant (:mod:`eddy_gym.plant.rig`) draws
``6 C + 4`` more after those (:func:`rig_errors`: pixel bias, outlier bursts,
background flow), so the nominal plant's streams do not depend on it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from eddy_gym.observation import fill_observation_row
from eddy_gym.plant.dynamics import advance

__all__ = [
    "n_uniforms",
    "mix_targets",
    "drift_weight",
    "rig_errors",
    "detect",
    "delay",
    "track",
    "detect_switch",
    "check_lost",
    "score",
    "step",
    "step_parallel",
    "start_sensors",
    "observe",
    "triangulate_one",
]


def n_uniforms(n_cameras: int, rig: bool = False) -> int:
    """Uniform draws per trial and update (``rig``: on the rig plant)."""
    return 4 * n_cameras + 2 + (6 * n_cameras + 4 if rig else 0)


@njit(cache=True)
def _box_muller(u1, u2):  # pragma: no cover - compiled
    r = math.sqrt(-2.0 * math.log(max(u1, 1e-300)))
    return r * math.cos(2.0 * math.pi * u2), r * math.sin(2.0 * math.pi * u2)


@njit(cache=True)
def mix_targets(e, plant, episode, cmd, const):  # pragma: no cover - compiled
    """Coil targets of trial ``e``: ``clip(coupling @ cmd, -limit, limit)`` (A) into ``plant[e].target``."""
    c = const[0]
    pl = plant[e]
    n = cmd.shape[0]
    if c.identity_coupling:
        for i in range(n):
            pl.target[i] = cmd[i]
        return
    cp = episode[e].coupling
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += cp[i, j] * cmd[j]
        pl.target[i] = min(max(acc, -c.limit), c.limit)


@njit(cache=True)
def drift_weight(e, plant, episode, const, z):  # pragma: no cover - compiled
    """One step of trial ``e``'s true weight (N): nominal + linear ramp (zero but on the rig plant)
    + an Ornstein-Uhlenbeck drift, stepped with the standard normal ``z``."""
    ep = episode[e]
    pl = plant[e]
    c = const[0]
    before = ep.weight_nominal + ep.weight_ramp * (pl.t - c.dt)
    centre = ep.weight_nominal + ep.weight_ramp * pl.t
    pl.weight = centre + (pl.weight - before) * c.drift_decay + ep.drift_std * z


@njit(cache=True)
def rig_errors(e, plant, episode, sensors, const, u):  # pragma: no cover - compiled
    """The rig plant's per-update errors of trial ``e`` from its uniforms ``u`` (:func:`n_uniforms`
    beyond the nominal ones): one Ornstein-Uhlenbeck step of each camera's pixel bias and of the
    bath's flow, and the outlier bursts (a burst starts with probability ``burst_p`` per frame,
    lasts ``burst_lo..burst_hi`` frames and displaces the blob by one draw held for its length)."""
    c = const[0]
    ep = episode[e]
    s = sensors[e]
    pl = plant[e]
    n_cam = s.bias.shape[0]
    base = 4 * n_cam + 2
    bias_noise = ep.bias_std * math.sqrt(1.0 - c.bias_decay * c.bias_decay)
    for k in range(n_cam):
        z1, z2 = _box_muller(u[base + 2 * k], u[base + 2 * k + 1])
        s.bias[k, 0] = s.bias[k, 0] * c.bias_decay + bias_noise * z1
        s.bias[k, 1] = s.bias[k, 1] * c.bias_decay + bias_noise * z2
    base += 2 * n_cam
    for k in range(n_cam):
        if s.burst_left[k] > 0:
            s.burst_left[k] -= 1
        elif u[base + 4 * k] < ep.burst_p:
            span = c.burst_hi - c.burst_lo + 1
            s.burst_left[k] = min(c.burst_lo + int(u[base + 4 * k + 1] * span), c.burst_hi)
            z1, z2 = _box_muller(u[base + 4 * k + 2], u[base + 4 * k + 3])
            s.burst_off[k, 0] = c.burst_std * z1
            s.burst_off[k, 1] = c.burst_std * z2
    base += 4 * n_cam
    f1, f2 = _box_muller(u[base], u[base + 1])
    f3, _ = _box_muller(u[base + 2], u[base + 3])
    pl.flow[0] = pl.flow[0] * c.flow_decay + c.flow_noise * f1
    pl.flow[1] = pl.flow[1] * c.flow_decay + c.flow_noise * f2
    pl.flow[2] = pl.flow[2] * c.flow_decay + c.flow_noise * f3


@njit(cache=True)
def triangulate_one(projections, px, seen, out):  # pragma: no cover - compiled
    """DLT triangulation of one point (the algebra of :func:`eddy_gym.sensing.cameras.triangulate`)."""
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
def detect(e, plant, episode, sensors, const, u, out):  # pragma: no cover - compiled
    """One camera frame of trial ``e``: noisy detections of its true position, triangulated.

    :param u: this update's uniforms (at least 4 C)
    :param out: (3,) the triangulated position (m), NaN if fewer than two cameras saw it
    :return: whether the frame gave a position
    """
    c = const[0]
    proj = c.projections
    n_cam = proj.shape[0]
    return _detect_into(
        plant[e].pos, episode[e], sensors[e], c, u, np.empty((n_cam, 2)), np.empty(n_cam, dtype=np.bool_), out
    )


@njit(cache=True)
def _detect_into(pos, ep, s, c, u, px, seen, out):  # pragma: no cover - compiled
    """:func:`detect` with caller-provided scratch ``px`` (C, 2) and ``seen`` (C,); on the rig plant
    each camera's pixel bias and any outlier burst (sensor record ``s``) displace its detection."""
    proj = c.projections
    n_cam = proj.shape[0]
    for k in range(n_cam):
        hx = proj[k, 0, 3]
        hy = proj[k, 1, 3]
        hz = proj[k, 2, 3]
        for j in range(3):
            hx += proj[k, 0, j] * pos[j]
            hy += proj[k, 1, j] * pos[j]
            hz += proj[k, 2, j] * pos[j]
        is_out = u[4 * k + 1] < ep.outlier
        sd = ep.outlier_std if is_out else ep.pixel_std
        n1, n2 = _box_muller(u[4 * k + 2], u[4 * k + 3])
        px[k, 0] = hx / hz + sd * n1
        px[k, 1] = hy / hz + sd * n2
        if c.rig:
            px[k, 0] += s.bias[k, 0]
            px[k, 1] += s.bias[k, 1]
            if s.burst_left[k] > 0:
                px[k, 0] += s.burst_off[k, 0]
                px[k, 1] += s.burst_off[k, 1]
        inside = hz > 0 and 0 <= px[k, 0] < c.sizes[k, 0] and 0 <= px[k, 1] < c.sizes[k, 1]
        seen[k] = inside and u[4 * k] >= ep.dropout
    return triangulate_one(proj, px, seen, out)


@njit(cache=True)
def delay(e, sensors, episode, meas, ok):  # pragma: no cover - compiled
    """Push this frame into trial ``e``'s delay line; deliver the one captured ``latency_frames`` updates ago.

    Slot 0 is this frame, slot L is delivered now: ``sensors[e].delivered`` is its
    position (m), NaN if that frame gave none.  Returns whether one was delivered.
    """
    s = sensors[e]
    buf, valid = s.meas_buf, s.valid_buf
    for slot in range(buf.shape[0] - 1, 0, -1):
        for j in range(3):
            buf[slot, j] = buf[slot - 1, j]
        valid[slot] = valid[slot - 1]
    for j in range(3):
        buf[0, j] = meas[j]
    valid[0] = 1 if ok else 0
    lat = episode[e].latency_frames
    got = valid[lat] != 0
    for j in range(3):
        s.delivered[j] = buf[lat, j] if got else np.nan
    return got


@njit(cache=True)
def track(e, sensors, t):  # pragma: no cover - compiled
    """The measurement tracker of trial ``e`` at time ``t`` (s), as :meth:`MeasurementTracker.update`."""
    s = sensors[e]
    got = True
    for j in range(3):
        if not math.isfinite(s.delivered[j]):
            got = False
    if got:
        dt = t - s.last_t
        for j in range(3):
            m = s.delivered[j]
            s.vel[j] = (m - s.last[j]) / dt if dt > 0 else 0.0
            s.last[j] = m
        s.last_t = t
    s.age = t - s.last_t
    s.fresh = got


@njit(cache=True)
def detect_switch(e, book, cmd, threshold):  # pragma: no cover - compiled
    """Online coil-switch flag of trial ``e`` for commanded currents ``cmd`` (A), as
    :func:`eddy_gym.tasks.metrics.switch_flags`: a sign change with a swing of at least ``threshold``
    against any command within the window."""
    b = book[e]
    hist = b.switch_hist
    w = hist.shape[0]
    n_coil = cmd.shape[0]
    flag = False
    for h in range(min(b.switch_count, w)):
        for j in range(n_coil):
            before = hist[h, j]
            now = cmd[j]
            if before * now < 0 and abs(now - before) >= threshold:
                flag = True
    for h in range(w - 1, 0, -1):
        for j in range(n_coil):
            hist[h, j] = hist[h - 1, j]
    for j in range(n_coil):
        hist[0, j] = cmd[j]
    b.switch_count = min(b.switch_count + 1, w)
    return flag


@njit(cache=True)
def check_lost(e, plant, episode, const):  # pragma: no cover - compiled
    """Whether trial ``e``'s sample is lost: it touched a wall, its centre is within one radius of
    a face, or its state is no longer finite."""
    c = const[0]
    pl = plant[e]
    r = episode[e].radius
    near = pl.contact
    for j in range(3):
        p = pl.pos[j]
        if not (math.isfinite(p) and math.isfinite(pl.vel[j])):
            near = True
        elif p - r <= c.box_lo[j] + 1e-12 or p + r >= c.box_hi[j] - 1e-12:
            near = True
    return near


@njit(cache=True)
def score(e, plant, ref_pos, cmd, prev_cmd, lost, const):  # pragma: no cover - compiled
    """Reward of trial ``e``'s update (see :class:`eddy_gym.envs.simulation.RewardWeights`)."""
    c = const[0]
    pl = plant[e]
    err = 0.0
    for j in range(3):
        d = pl.pos[j] - ref_pos[j]
        err += d * d
    err = math.sqrt(err) / c.err_scale
    if not math.isfinite(err):
        err = c.err_cap
    p2 = 0.0
    d2 = 0.0
    for j in range(cmd.shape[0]):
        p2 += cmd[j] * cmd[j]
        dd = cmd[j] - prev_cmd[j]
        d2 += dd * dd
    r = -c.w_track * min(err, c.err_cap) - c.w_power * p2 / c.n_i2 - c.w_delta * d2 / c.n_i2
    if lost:
        remaining = min(float(max(c.max_steps - pl.k, 0)), c.loss_horizon)
        r -= c.loss_penalty + c.w_track * c.err_cap * remaining
    return r


@njit(cache=True)
def _first_bad_action(actions):  # pragma: no cover - compiled
    """The flat index of the first action that is not finite, or -1."""
    n_env, n_coil = actions.shape
    for e in range(n_env):
        for j in range(n_coil):
            if not math.isfinite(actions[e, j]):
                return e * n_coil + j
    return -1


@njit(cache=True)
def _step_trial(
    e, active, actions, blocks, block_pos, ref_table_pos, ref_table_vel, plant, episode, sensors, book, const, obs,
    ref_pos, ref_vel, meas, px, seen, work, cmd,
):  # pragma: no cover - compiled  # fmt: skip
    """One update of trial ``e`` (see :func:`step`) with scratch ``meas`` (3,), ``px`` (C, 2), ``seen``
    (C,), ``work`` (4, n) and ``cmd`` (n,); returns 1 if the trial's block is used up, else 0.
    The parallel driver calls this kernel; inlined into its prange loop, numba 0.68 lost the
    writes to ``plant[e].cmd``."""
    c = const[0]
    n_cam = c.projections.shape[0]
    n_coil = actions.shape[1]
    b = book[e]
    pl = plant[e]
    row = 0 if ref_table_pos.shape[0] == 1 else e
    k = min(pl.k + 1 if active[e] else pl.k, c.max_steps)  # the reference at the new time
    for j in range(3):
        ref_pos[e, j] = ref_table_pos[row, k, j]
        ref_vel[e, j] = ref_table_vel[row, k, j]
    if active[e]:
        for j in range(n_coil):
            cmd[j] = max(min(actions[e, j], 1.0), -1.0) * c.limit
        u = blocks[e, block_pos[e]]
        block_pos[e] += 1
        mix_targets(e, plant, episode, cmd, const)
        advance(e, plant, episode, const, work)
        pl.t += c.dt
        pl.k += 1
        z, _ = _box_muller(u[4 * n_cam], u[4 * n_cam + 1])
        drift_weight(e, plant, episode, const, z)
        if c.rig:
            rig_errors(e, plant, episode, sensors, const, u)
        ok = _detect_into(pl.pos, episode[e], sensors[e], c, u, px, seen, meas)
        delay(e, sensors, episode, meas, ok)
        track(e, sensors, pl.t)
        b.switch = detect_switch(e, book, cmd, c.switch_threshold)
        lost = check_lost(e, plant, episode, const)
        pl.lost = pl.lost or lost
        b.reward = score(e, plant, ref_pos[e], cmd, pl.cmd, lost, const)
        b.terminated = lost
        b.truncated = (pl.k >= c.max_steps) and not lost
        for j in range(n_coil):
            pl.cmd[j] = cmd[j]
    else:
        b.reward = 0.0
        b.terminated = False
        b.truncated = False
        b.switch = False
    s = sensors[e]
    fill_observation_row(
        obs[e], c.obs_off, c.centre, c.limit, s.last, s.vel, ref_pos[e], ref_vel[e], pl.cmd, s.age, s.fresh, pl.t
    )
    return 1 if block_pos[e] >= blocks.shape[1] else 0


_step_trial_inline = njit(inline="always")(_step_trial.py_func)  # never compiled alone: nothing to cache
"""The same update inlined into the serial driver: a first run then compiles one kernel less (about
0.7 s of a single-trial run's compile)."""


@njit(cache=True)
def step(
    active,
    actions,
    blocks,
    block_pos,
    ref_table_pos,
    ref_table_vel,
    plant,
    episode,
    sensors,
    book,
    const,
    obs,
    ref_pos,
    ref_vel,
):  # pragma: no cover - compiled
    """Advance every ``active`` trial one control update with normalised ``actions`` (N, n) in [-1, 1]
    (clipped, times the current limit: the commanded currents, A).

    Each active trial takes this update's uniforms from its block, ``blocks[e, block_pos[e]]``,
    and moves ``block_pos[e]`` on.  ``ref_table_pos``/``ref_table_vel`` (1 or N, T, 3) are the
    reference tables (one shared by every trial, or one per trial); ``ref_pos``/``ref_vel`` (N, 3)
    receive the references at the new time and ``obs`` (N, D) every trial's observation (inactive
    trials: unchanged state).

    Returns -1 - (the first non-finite action's flat index), changing nothing, if an action is not
    finite; else the number of trials whose block is used up (the caller refills it before their
    next update).
    """
    bad = _first_bad_action(actions)
    if bad >= 0:
        return -1 - bad
    n_cam = const[0].projections.shape[0]
    n_coil = actions.shape[1]
    meas, px, seen = np.empty(3), np.empty((n_cam, 2)), np.empty(n_cam, dtype=np.bool_)
    work, cmd = np.empty((4, n_coil)), np.empty(n_coil)
    used_up = 0
    for e in range(plant.shape[0]):
        used_up += _step_trial_inline(
            e, active, actions, blocks, block_pos, ref_table_pos, ref_table_vel, plant, episode, sensors, book,
            const, obs, ref_pos, ref_vel, meas, px, seen, work, cmd,
        )  # fmt: skip
    return used_up


@njit(cache=True, parallel=True)
def step_parallel(
    active, actions, blocks, block_pos, ref_table_pos, ref_table_vel, plant, episode, sensors, book, const, obs,
    ref_pos, ref_vel, n_chunks,
):  # pragma: no cover - compiled  # fmt: skip
    """:func:`step` with the trials split into ``n_chunks`` contiguous chunks run on numba's threads.

    The trials share nothing, so every trial's numbers are those of :func:`step`, to the last bit,
    whatever the number of chunks or threads.
    """
    bad = _first_bad_action(actions)
    if bad >= 0:
        return -1 - bad
    n_cam = const[0].projections.shape[0]
    n_coil = actions.shape[1]
    n_env = plant.shape[0]
    used = np.zeros(n_chunks, dtype=np.int64)
    for chunk in prange(n_chunks):
        meas, px, seen = np.empty(3), np.empty((n_cam, 2)), np.empty(n_cam, dtype=np.bool_)
        work, cmd = np.empty((4, n_coil)), np.empty(n_coil)
        here = 0  # summed locally: one shared counter written per trial would bounce between the cores
        for e in range(chunk * n_env // n_chunks, (chunk + 1) * n_env // n_chunks):
            here += _step_trial(
                e, active, actions, blocks, block_pos, ref_table_pos, ref_table_vel, plant, episode, sensors,
                book, const, obs, ref_pos, ref_vel, meas, px, seen, work, cmd,
            )  # fmt: skip
        used[chunk] = here
    return used.sum()


@njit(cache=True)
def start_sensors(rows, uniforms, assumed, plant, episode, sensors, const):  # pragma: no cover - compiled
    """Sensors of freshly reset trials ``rows``: the sample rests at its start, so every buffered
    frame sees it there (one capture with ``uniforms[k]`` for row ``rows[k]``); the tracker starts
    from that measurement, at rest, at t = 0, or from ``assumed[k]`` (m; where the sample was put,
    as an operator knows it, not its true position) if the frame gave none."""
    meas = np.empty(3)
    for k in range(rows.shape[0]):
        e = rows[k]
        ok = detect(e, plant, episode, sensors, const, uniforms[k], meas)
        s = sensors[e]
        for slot in range(s.meas_buf.shape[0]):
            for j in range(3):
                s.meas_buf[slot, j] = meas[j]
            s.valid_buf[slot] = 1 if ok else 0
        for j in range(3):
            s.delivered[j] = meas[j] if ok else np.nan
            s.last[j] = meas[j] if ok else assumed[k, j]
            s.vel[j] = 0.0
        s.last_t = plant[e].t
        s.age = 0.0
        s.fresh = ok


@njit(cache=True)
def observe(plant, sensors, const, ref_pos, ref_vel, obs):  # pragma: no cover - compiled
    """Every trial's observation row into ``obs`` (N, D) from its tracker and the reference."""
    c = const[0]
    for e in range(plant.shape[0]):
        s = sensors[e]
        pl = plant[e]
        fill_observation_row(
            obs[e], c.obs_off, c.centre, c.limit, s.last, s.vel, ref_pos[e], ref_vel[e], pl.cmd, s.age, s.fresh, pl.t
        )
