"""The PID + SQP controller's rows: their state records, the fixed settings, and the compiled kernels run on them.

:class:`ControllerRows` holds one :func:`baselines.compiled_controller.row_dtype`
record per row and the :func:`baselines.compiled_controller.settings_dtype`
record copied from the policy's components (filter, PID gains, allocator,
plan).  Every update of every row runs through the kernels of
:mod:`baselines.compiled_controller`: all rows of a batch in one call of each
kernel (the policy's compiled path), or one row as a batch of one
(:class:`baselines.pid_sqp_controller.PidSqpController`).  A row's restart
(its filter's start state, the stable-island start currents) is seeded here in
Python: restarts are rare.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from baselines.compiled_controller import (
    OBSERVER_CODES,
    STRATEGY_CODES,
    allocate_at,
    allocate_rows,
    request_rows,
    row_dtype,
    settings_dtype,
)
from baselines.ekf import EKF
from baselines.pid import PID
from baselines.scale_ekf import ScaleEKF

if TYPE_CHECKING:
    from baselines.pid_sqp_policy import PidSqpPolicy

__all__ = ["ControllerRows"]


class ControllerRows:
    """The state of a batch of PID + SQP controller rows and the settings they run with.

    Rows are addressed by the index of their first row, ``first``, and a batch of observations
    (M, D) covers rows ``first .. first + M - 1``.

    :param policy: the policy whose options (observer, gate, gains, strategy, allocator, plan,
        start currents) the rows run
    """

    def __init__(self, policy: PidSqpPolicy) -> None:
        self.policy = policy
        m = policy.model
        gate = policy.gate_chi2 if policy.gate else None
        if policy.observer == "paper":
            self.filter: EKF = EKF(
                m, policy.dt, policy.tuning.accel_noise, gate=gate, max_rejections=policy.max_rejections
            )
        else:
            self.filter = ScaleEKF(
                m,
                policy.dt,
                policy.tuning.accel_noise,
                gate=gate,
                max_rejections=policy.max_rejections,
                scale_noise=policy.scale_noise,
                scale_std=policy.scale_std,
            )
        self.pid = PID(m, policy.dt, policy.bandwidth_hz)
        self.settings = self._settings()
        self.model = self.filter._model
        plan = policy.plan
        n = policy.system.n_coils
        # writable copies: a read-only plan would be another type to numba, one more kernel to compile
        self.plan_times = np.array(plan.times if plan is not None else np.zeros(2), dtype=float, order="C")
        self.plan_currents = np.array(plan.currents if plan is not None else np.zeros((2, n)), dtype=float, order="C")
        self.rows = self.blank(0)

    def blank(self, n: int) -> NDArray[np.void]:
        """``n`` zeroed row records (of this policy's layout)."""
        return np.zeros(n, row_dtype(self.policy.system.n_coils, self.filter.latency_frames, self.filter.n_states))

    def _settings(self) -> NDArray[np.void]:
        """The (1,) settings record: the filter's, the PID's, the allocator's and the policy's options (SI)."""
        p, ekf, pid, alloc = self.policy, self.filter, self.pid, self.policy.allocator
        src = alloc.src
        st = np.zeros(1, settings_dtype(p.system.n_coils, len(src.positions), len(alloc.fallback_starts)))
        st["dt"], st["latency_frames"], st["r"] = p.dt, ekf.latency_frames, ekf.r
        st["gate"] = -1.0 if ekf.gate is None else ekf.gate
        st["max_rejections"], st["gains"] = ekf.max_rejections, pid.gains
        st["integral_bound"], st["force_limit"], st["error_limit"] = (
            pid._integral_bound,
            pid.force_limit,
            pid.error_limit,
        )
        st["weight"], st["drag"], st["alloc_scale"] = p.model.weight, p.model.drag, alloc.scale
        st["w"], st["lb"], st["ub"], st["max_iter"] = alloc.w, alloc.lb, alloc.ub, alloc.max_iter
        st["stall"] = alloc.stall_iterations
        st["fallback"], st["strategy"] = alloc.fallback_starts, STRATEGY_CODES[p.strategy]
        st["src_pos"], st["src_mom"], st["src_coil"] = src.positions, src.moments, src.coil
        st["observer"], st["scale_noise"] = OBSERVER_CODES[p.observer], p.scale_noise
        st["limit"], st["centre"], st["obs_off"] = p.system.current_limit, p.layout.centre, p.layout.core_offsets
        return st

    def new(self, n: int) -> None:
        """Fresh rows for a batch of ``n``; each must be restarted before its first update."""
        self.rows = self.blank(n)

    def restart(self, batch: NDArray[np.float64], restart: NDArray[np.bool_], first: int = 0) -> None:
        """Seed the rows in ``restart`` from their start observation in ``batch`` (M, D).

        A row starts with its filter at rest at the measured position and its currents at the
        policy's :meth:`~baselines.pid_sqp_policy.PidSqpPolicy.initial_currents` (A).
        """
        if not restart.any():
            return
        decoded = self.policy.layout.decode(batch[restart])
        ekf = self.filter
        for k, e in enumerate(np.nonzero(restart)[0]):
            ekf.reset(decoded["meas_pos"][k], decoded["currents"][k])
            r = self.rows[first + e : first + e + 1]
            r["x_d"], r["p_d"], r["i_d"] = ekf.x_d, ekf.p_d, ekf.i_d
            r["queued"] = ekf.latency_frames
            r["queue"][0, : ekf.latency_frames] = ekf.i_d
            r["x"], r["i_now"] = ekf.x, ekf.i_now
            r["rejections"], r["n_rejected"], r["integral"] = 0, 0, 0.0
            r["success"], r["first"] = True, True
            r["currents"] = self.policy.initial_currents(decoded["ref_pos"][k])

    def _part(self, batch: NDArray[np.float64], first: int) -> NDArray[np.void]:
        """The rows (a view) that ``batch`` covers from row ``first``."""
        return self.rows[first : first + len(batch)]

    def request(self, batch: NDArray[np.float64], first: int = 0) -> None:
        """The first half of an update: each row's filter update and PID force request (left in its
        ``force_desired``, N)."""
        request_rows(batch, self._part(batch, first), self.settings, self.model)

    def allocate(self, batch: NDArray[np.float64], extra: NDArray[np.float64], first: int = 0) -> NDArray[np.float32]:
        """The second half: allocate each row's force request plus ``extra`` (M, 3) (N); returns the
        actions (M, n) (currents / limit, clipped to [-1, 1], float32)."""
        out = np.empty((len(batch), self.policy.system.n_coils), dtype=np.float32)
        allocate_rows(batch, out, self._part(batch, first), self.settings, extra, self.plan_times, self.plan_currents)
        return out

    def step(self, batch: NDArray[np.float64], first: int = 0) -> NDArray[np.float32]:
        """One whole update (:meth:`request`, then :meth:`allocate` with no extra force); returns the actions."""
        # two compiled calls, not one kernel calling both: such a kernel would link and compile the
        # whole filter and allocator trees once more on a first run (about 4 s), for no speed
        self.request(batch, first)
        return self.allocate(batch, np.zeros((len(batch), 3)), first)

    def peek_request(
        self, batch: NDArray[np.float64], rows: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """What :meth:`request` would give rows ``rows`` for ``batch`` (len(rows), D), changing nothing:
        (force requests (M, 3) (N), filter states (M, 6), error integrals (M, 3) (m s), force gains (M, 2):
        the estimate and its standard deviation, 1 and 0 for a filter without the gain)."""
        sub = self.rows[np.asarray(rows, dtype=np.int64)]  # a copy: the rows themselves are untouched
        request_rows(batch, sub, self.settings, self.model)
        gain = np.column_stack([np.ones(len(sub)), np.zeros(len(sub))])
        if sub["x"].shape[1] > 6:
            gain = np.column_stack([sub["x"][:, 6], np.sqrt(np.maximum(sub["p_d"][:, 6, 6], 0.0))])
        return sub["force_desired"].copy(), sub["x"][:, :6].copy(), sub["integral"].copy(), gain

    def allocate_at(
        self, positions: NDArray[np.float64], forces: NDArray[np.float64], currents: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """The allocator alone: currents for ``forces`` (M, 3) (N) at ``positions`` (M, 3) (m), closest
        to and warm-started from ``currents`` (M, n) (A, updated in place); returns each row's success."""
        ok = np.zeros(len(positions), dtype=np.bool_)
        allocate_at(positions, forces, currents, ok, self.settings)
        return ok
