"""The compiled, batched path of the PID + SQP controller: two kernel calls per batch and update.

The controller of :class:`baselines.PidSqpPolicy` (EKF -> PID -> SQP
allocation) for every row of a batch in two compiled loops (:func:`request_rows`: filter and
PID; :func:`allocate_rows`: the allocation): the policy's
only implementation of the control law.  Its per-row path
(:class:`baselines.pid_sqp_controller.PidSqpController`) calls these kernels
with a batch of one.  The pieces are those of the standalone components
(:func:`baselines.ekf._predict` or :func:`baselines.scale_ekf.predict_scaled`,
:func:`baselines.ekf._kalman_update`,
:func:`baselines.sqp_kernel.allocate_multistart`, which
:class:`baselines.ForceAllocator` runs too).  Restarts (the stable-island
search at a new start point) stay in Python
(:class:`baselines.controller_rows.ControllerRows`): they are rare.

State per row is a record of :func:`row_dtype`; the fixed settings are one
record of :func:`settings_dtype` (SI, forces scaled by
:data:`baselines.scaling.SOLVER_UNITS_PER_NEWTON` inside the allocation, as there).
"""

from __future__ import annotations

from typing import cast

import numpy as np
from numba import njit, types
from numba.extending import overload

from baselines.ekf import _currents, _kalman_update, _predict, dp5_step
from baselines.scale_ekf import ScaleEKF, clamp_scale, predict_scaled, propagate_scaled, states_updated
from baselines.scaling import SOLVER_UNITS_PER_NEWTON
from baselines.sqp_kernel import allocate_multistart, force_quadratics
from eddy_gym.kernels.fastfield import actuation_at
from eddy_gym.observation import CORE_FIELDS, POSITION_SCALE, TIME_SCALE, VELOCITY_SCALE
from eddy_gym.renamed import renamed_keywords

__all__ = [
    "row_dtype",
    "settings_dtype",
    "STRATEGY_CODES",
    "OBSERVER_CODES",
    "request_rows",
    "allocate_rows",
    "allocate_at",
    "forward_row",
]

STRATEGY_CODES = {"min-delta": 0, "min-power": 1, "reference": 2}
OBSERVER_CODES = {"paper": 0, "force-scale": 1}
_NAMES = tuple(f.name for f in CORE_FIELDS)
_MEAS_POS, _REF_POS, _REF_VEL = _NAMES.index("meas_pos"), _NAMES.index("ref_pos"), _NAMES.index("ref_vel")
_CURRENTS, _MEAS_FRESH, _TIME = _NAMES.index("currents"), _NAMES.index("meas_fresh"), _NAMES.index("time")


@renamed_keywords(latency="latency_frames")
def row_dtype(n_coils: int, latency_frames: int, n_states: int = 6) -> np.dtype:
    """One row's controller state: the EKF's delayed estimate and covariance, its present estimate
    (``n_states``: 6 for the paper's filter, 7 with the force scale) and command queue, the PID
    integral, the last allocation."""
    return np.dtype(
        [
            ("x_d", "f8", (n_states,)),
            ("p_d", "f8", (n_states, n_states)),
            ("i_d", "f8", (n_coils,)),
            ("queue", "f8", (latency_frames + 1, n_coils)),
            ("queued", "i8"),
            ("x", "f8", (n_states,)),
            ("i_now", "f8", (n_coils,)),
            ("rejections", "i8"),
            ("n_rejected", "i8"),
            ("integral", "f8", (3,)),
            ("success", "b1"),
            ("first", "b1"),
            ("currents", "f8", (n_coils,)),
            ("force_desired", "f8", (3,)),
        ],
        align=True,
    )


def settings_dtype(n_coils: int, n_sources: int, n_fallback: int) -> np.dtype:
    """The controller's fixed settings (one record)."""
    return np.dtype(
        [
            ("dt", "f8"),
            ("latency_frames", "i8"),
            ("r", "f8", (3, 3)),
            ("gate", "f8"),
            ("max_rejections", "i8"),
            ("gains", "f8", (3,)),
            ("integral_bound", "f8"),
            ("force_limit", "f8"),
            ("error_limit", "f8"),
            ("weight", "f8"),
            ("drag", "f8"),
            ("alloc_scale", "f8"),
            ("w", "f8", (n_coils, n_coils)),
            ("lb", "f8", (n_coils,)),
            ("ub", "f8", (n_coils,)),
            ("max_iter", "i8"),
            ("stall", "i8"),
            ("fallback", "f8", (n_fallback, n_coils)),
            ("strategy", "i8"),
            ("src_pos", "f8", (n_sources, 3)),
            ("src_mom", "f8", (n_sources, 3)),
            ("src_coil", "i8", (n_sources,)),
            ("limit", "f8"),
            ("centre", "f8", (3,)),
            ("obs_off", "i8", (len(CORE_FIELDS),)),
            ("observer", "i8"),
            ("scale_noise", "f8"),
        ],
        align=True,
    )


@njit(cache=True, inline="always")
def _sources(s):  # pragma: no cover - compiled
    """The settings' sources as plain arrays (copies): the filter kernels then have the types the
    Python-side filter passes at a row's restart, so each compiles once, not once per caller."""
    return s.src_pos.copy(), s.src_mom.copy(), s.src_coil.copy()


def _scaled(r: types.Type) -> bool:
    """Whether a row record's type is the force-scale filter's (:attr:`ScaleEKF.n_states` states; the
    paper's filter has 6). :class:`~baselines.controller_rows.ControllerRows` builds the rows from
    its filter and the settings' ``observer`` from the same policy, so the two always agree."""
    if not isinstance(r, types.Record):
        return False
    field = cast(types.NestedArray, r.typeof("x_d"))
    return bool(field.shape[0] == ScaleEKF.n_states)


def _predict_row(r, x, p, i, cmd, s, model):
    """One period's prediction by row ``r``'s observer (the paper's 6-state filter or the force-scale
    one), chosen when compiled from the row's record type: a kernel compiles only its own observer."""
    raise NotImplementedError("compiled only: called from request_rows")


@overload(_predict_row)
def _predict_row_impl(r, x, p, i, cmd, s, model):
    if _scaled(r):

        def scaled(r, x, p, i, cmd, s, model):  # pragma: no cover - compiled
            sp, sm, sc = _sources(s)
            return predict_scaled(x, p, i, cmd, s.dt, sp, sm, sc, model, s.scale_noise)

        return scaled

    def paper(r, x, p, i, cmd, s, model):  # pragma: no cover - compiled
        sp, sm, sc = _sources(s)
        return _predict(x, p, i, cmd, s.dt, sp, sm, sc, model)

    return paper


def _propagate_state(r, x, i, cmd, s, model):
    """:func:`_predict_row`'s state and currents alone (the same arithmetic), without the covariance."""
    raise NotImplementedError("compiled only: called from forward_row")


@overload(_propagate_state)
def _propagate_state_impl(r, x, i, cmd, s, model):
    if _scaled(r):

        def scaled(r, x, i, cmd, s, model):  # pragma: no cover - compiled
            sp, sm, sc = _sources(s)
            return propagate_scaled(x, i, cmd, s.dt, sp, sm, sc, model)

        return scaled

    def paper(r, x, i, cmd, s, model):  # pragma: no cover - compiled
        sp, sm, sc = _sources(s)
        return dp5_step(x, i, cmd, s.dt, sp, sm, sc, model), _currents(i, cmd, model[0], s.dt)

    return paper


@njit(cache=True)
def forward_row(r, s, model):  # pragma: no cover - compiled
    """The present estimate of row record ``r``: the delayed one propagated over the queued commands.

    Only the state: the present covariance feeds nothing (the update works on the delayed one), so
    the compiled path skips its linearisation and propagation."""
    x, i = r.x_d.copy(), r.i_d.copy()
    for k in range(r.queued):
        x, i = _propagate_state(r, x, i, r.queue[k].copy(), s, model)
    _set(r.x, x)
    _set(r.i_now, i)


@njit(cache=True, inline="always")
def _set(dst, src):  # pragma: no cover - compiled
    """``dst[:] = src`` for 1-d arrays of one length, element by element: a slice assignment
    also compiles numba's shape-error message, seconds of a first run."""
    for a in range(dst.shape[0]):
        dst[a] = src[a]


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _ekf_step(r, s, model, command, z, fresh):  # pragma: no cover - compiled
    """:meth:`baselines.ekf.EKF.step`: queue the command, advance the delayed estimate, update, forward."""
    lat = s.latency_frames
    _set(r.queue[r.queued], command)
    r.queued += 1
    if r.queued > lat:
        oldest = r.queue[0].copy()
        for k in range(r.queued - 1):
            _set(r.queue[k], r.queue[k + 1])
        r.queued -= 1
        x, p, i = _predict_row(r, r.x_d.copy(), r.p_d.copy(), r.i_d.copy(), oldest, s, model)
        _set(r.x_d, x)
        for a in range(p.shape[0]):
            _set(r.p_d[a], p[a])
        _set(r.i_d, i)
    if fresh:
        reacquire = r.rejections >= s.max_rejections
        gate = np.inf if s.gate <= 0 or reacquire else s.gate
        n_update = states_updated(reacquire) if s.observer == 1 else -1
        if _kalman_update(r.x_d, r.p_d, z, s.r, gate, n_update):
            r.rejections = 0
        else:
            r.rejections += 1
            r.n_rejected += 1
        if s.observer == 1:
            clamp_scale(r.x_d)
    forward_row(r, s, model)


@njit(cache=True)
def _pid_force(r, s, ref_pos, ref_vel):  # pragma: no cover - compiled
    """:meth:`baselines.pid.PID.force` on the present estimate, integrating while the last allocation succeeded."""
    ki, kp, kd = s.gains[0], s.gains[1], s.gains[2]
    el, lim, fl = s.error_limit, s.integral_bound, s.force_limit
    out = np.empty(3)
    for j in range(3):
        e = min(max(r.x[j] - ref_pos[j], -el), el)
        de = r.x[3 + j] - ref_vel[j]
        if r.success:
            r.integral[j] = min(max(r.integral[j] + e * s.dt, -lim), lim)
        hover = s.weight if j == 2 else 0.0
        f = hover + s.drag * ref_vel[j] - (ki * r.integral[j] + kp * e + kd * de)
        out[j] = min(max(f, -fl), fl)
    return out


@njit(cache=True)
def _plan_at(times, currents, t):  # pragma: no cover - compiled
    """:meth:`baselines.planner.CurrentPlan.at`: linear interpolation, held after the end."""
    m = times.shape[0]
    t = min(max(t, times[0]), times[m - 1])
    k = np.searchsorted(times, t, side="right") - 1
    k = min(max(k, 0), m - 2)
    w = (t - times[k]) / (times[k + 1] - times[k])
    return (1 - w) * currents[k] + w * currents[k + 1]


@njit(cache=True, inline="always")  # typed into its callers: no library of its own to compile
def _allocate(warm, s, position, force, iref):  # pragma: no cover - compiled
    """:meth:`baselines.allocation.ForceAllocator.solve` warm-started from the currents ``warm`` (A):
    currents (A) for ``force`` (N) at ``position`` (m) closest to ``iref`` (A), and whether it is reached."""
    a = actuation_at(position, s.src_pos, s.src_mom, s.src_coil, iref.shape[0])
    q = force_quadratics(a, s.alloc_scale * SOLVER_UNITS_PER_NEWTON)
    x, ok, _, _ = allocate_multistart(
        q,
        force * SOLVER_UNITS_PER_NEWTON,
        s.w,
        iref,
        s.lb,
        s.ub,
        warm,
        True,
        s.fallback,
        s.max_iter,
        s.stall,
    )
    return x, ok


@njit(cache=True)
def request_rows(obs, rows, settings, model):  # pragma: no cover - compiled
    """The first half of an update for every row: decode the observation, EKF, PID.

    Leaves each row's force request (N) in ``rows["force_desired"]``.
    :param obs: (N, D) observations; :param rows: (N,) records of :func:`row_dtype`
    :param settings: (1,) record of :func:`settings_dtype`; :param model: the EKF's (1,) model record
    """
    s = settings[0]
    off = s.obs_off
    n = rows[0].currents.shape[0]
    z = np.empty(3)
    ref_pos = np.empty(3)
    ref_vel = np.empty(3)
    cmd = np.empty(n)
    for e in range(obs.shape[0]):
        r = rows[e]
        o = obs[e]
        for j in range(3):
            z[j] = float(o[off[_MEAS_POS] + j]) * POSITION_SCALE + s.centre[j]
            ref_pos[j] = float(o[off[_REF_POS] + j]) * POSITION_SCALE + s.centre[j]
            ref_vel[j] = float(o[off[_REF_VEL] + j]) * VELOCITY_SCALE
        for j in range(n):
            cmd[j] = float(o[off[_CURRENTS] + j]) * s.limit
        fresh = float(o[off[_MEAS_FRESH]]) > 0.5
        if r.first:
            r.first = False  # the start observation seeds the filter; no update from it
        else:
            _ekf_step(r, s, model, cmd, z, fresh)
        _set(r.force_desired, _pid_force(r, s, ref_pos, ref_vel))


@njit(cache=True)
def allocate_rows(obs, out, rows, settings, extra, plan_times, plan_currents):  # pragma: no cover - compiled
    """The second half: allocate each row's force request plus ``extra`` (N, 3) (N) at its estimate.

    :param out: (N, n) float32 actions (currents / limit, clipped)
    :param plan_times, plan_currents: the ``reference`` strategy's plan (s; A), (T,) and (T, n)
    """
    s = settings[0]
    off = s.obs_off
    n = out.shape[1]
    fd = np.empty(3)
    for e in range(obs.shape[0]):
        r = rows[e]
        gain = r.x[6] if s.observer == 1 else 1.0  # the model force the estimated gain turns into the request
        for j in range(3):
            fd[j] = (r.force_desired[j] + extra[e, j]) / gain
        if s.strategy == 0:
            iref = r.currents.copy()
        elif s.strategy == 1:
            iref = np.zeros(n)
        else:
            iref = _plan_at(plan_times, plan_currents, float(obs[e, off[_TIME]]) * TIME_SCALE)
        x, ok = _allocate(r.currents, s, r.x[:3].copy(), fd, iref)
        r.success = ok
        for j in range(n):
            r.currents[j] = x[j]
            out[e, j] = min(max(x[j] / s.limit, -1.0), 1.0)


@njit(cache=True)
def allocate_at(positions, forces, currents, success, settings):  # pragma: no cover - compiled
    """Allocate ``forces`` (N, 3) (N) at ``positions`` (N, 3) (m), closest to and warm-started from
    ``currents`` (N, n) (A, updated in place; ``success`` (N,) too): the force action level."""
    s = settings[0]
    for e in range(positions.shape[0]):
        x, ok = _allocate(currents[e], s, positions[e].copy(), forces[e].copy(), currents[e].copy())
        success[e] = ok
        _set(currents[e], x)
