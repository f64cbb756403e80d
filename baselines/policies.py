"""The paper's controllers as policies with Stable-Baselines3's ``predict()`` signature.

Both read only the observation (decoded with the shared
:class:`eddy_gym.observation.ObservationLayout`), so they run unchanged in the
env and on the rig.  Both follow :class:`eddy_gym.policy.Policy`: a batch of
observations (N, D) is handled with one controller per row, and a controller
restarts only when told (``episode_start`` true for its row, or ``reset``).
Each carries the :class:`eddy_gym.policy.EnvSpec` it was built for (``spec``).

* :class:`PidSqpPolicy`: EKF -> PID -> SQP force allocation, with the paper's
  three current-reference strategies ``min-delta``, ``min-power``, ``reference``.
* :class:`OpenLoopPolicy`: plays the stable open-loop current plan; ignores measurements.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.allocation import ForceAllocator
from baselines.compiled_controller import (
    OBSERVER_CODES,
    STRATEGY_CODES,
    allocate_rows,
    request_rows,
    row_dtype,
    settings_dtype,
    step_rows,
)
from baselines.compiled_controller import allocate_at as _allocate_at
from baselines.ekf import DEFAULT_MAX_REJECTIONS as PAPER_MAX_REJECTIONS
from baselines.ekf import EKF, GATE_CHI2, check_max_rejections
from baselines.islands import stable_islands
from baselines.nominal import NominalModel
from baselines.pid import PID
from baselines.planner import CurrentPlan, plan_open_loop
from baselines.scale_ekf import DEFAULT_MAX_REJECTIONS as SCALE_MAX_REJECTIONS
from baselines.scale_ekf import DEFAULT_SCALE_NOISE, DEFAULT_SCALE_STD, ScaleEKF
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.observation import ObservationLayout
from eddy_gym.policy import EnvSpec, currents_to_actions
from eddy_gym.tasks.trajectories import TRAJECTORIES, Trajectory, make_trajectory

__all__ = ["PidSqpPolicy", "PidSqpController", "OpenLoopPolicy", "STRATEGIES", "OBSERVERS", "STARTS", "BatchedPolicy"]

STRATEGIES = ("min-delta", "min-power", "reference")
OBSERVERS = ("paper", "force-scale")
STARTS = ("island", "zero")
"""Where the allocation starts an episode (min-delta, min-power): the stiffest open-loop stable island
at the start point (the paper's), or zero currents (the first allocation then finds a low-power
solution, not open-loop stable at first, which min-delta carries on from)."""
MAX_REJECTIONS = {"paper": PAPER_MAX_REJECTIONS, "force-scale": SCALE_MAX_REJECTIONS}
"""Consecutive gated-out frames after which each observer accepts the next one (re-acquisition)."""


def _trajectory(system: CoilSystem, trajectory: str | Trajectory | None) -> Trajectory | None:
    if trajectory is None or isinstance(trajectory, Trajectory):
        return trajectory
    if trajectory not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {trajectory!r}; choose one of {sorted(TRAJECTORIES)}")
    if trajectory == "random":
        return None  # not plannable ahead; the policy adapts to the observed reference
    return make_trajectory(trajectory, system.workspace)


class BatchedPolicy:
    """Shared ``predict`` plumbing: one controller per observation row.

    The batch size is fixed by the first ``predict`` after construction or
    :meth:`reset`; a batch of another size is refused unless every row starts
    an episode.  A row's controller restarts only when told: ``episode_start``
    true for it, or :meth:`reset`.

    :param system: the coil system the policy controls
    :param control_hz: the control rate it was designed for (Hz)
    """

    supports_batch = True
    """``predict`` takes a batch (N, D), one controller per row."""

    def __init__(self, system: CoilSystem, control_hz: float = CONTROL_HZ) -> None:
        self.system = system
        self.control_hz = float(control_hz)
        self.layout = ObservationLayout.of(system)
        self.spec = EnvSpec.from_parts(system.name, self.layout, self.control_hz)
        self._controllers: list[Any] = []
        self._n_rows = 0
        self._pending = np.zeros(0, dtype=bool)

    def _new_controller(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def _new_rows(self, n: int) -> None:
        """Fresh controllers for a batch of ``n`` rows."""
        self._controllers = [self._new_controller() for _ in range(n)]

    def _act(self, batch: NDArray[np.float64], restart: NDArray[np.bool_]) -> NDArray[np.float32]:
        """Actions (N, n) for a batch; rows in ``restart`` start a new episode first."""
        decoded = self.layout.decode(batch)
        out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
        for k in range(len(batch)):
            row = {name: value[k] for name, value in decoded.items()}
            ctrl = self._controllers[k]
            if restart[k]:
                ctrl.reset(row)
            out[k] = currents_to_actions(ctrl.act(row), self.system.current_limit)
        return out

    def reset(self, mask: NDArray[np.bool_] | None = None) -> None:
        """Restart every row (``mask`` None: the next batch may have any size) or the rows in ``mask``."""
        if mask is None:
            self._n_rows = 0
            self._pending = np.zeros(0, dtype=bool)
            return
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape != self._pending.shape:
            raise ValueError(f"reset mask has {m.size} rows; the policy holds {self._n_rows} controllers")
        self._pending |= m

    def predict(
        self,
        observation: NDArray[np.floating],
        state: Any = None,
        episode_start: NDArray[np.bool_] | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Actions (normalised currents in [-1, 1]) for one observation (D,) or a batch (N, D)."""
        batch, restart, single = self._prepare(observation, episode_start)
        out = self._act(batch, restart)
        return (out[0] if single else out), state

    def _prepare(
        self, observation: NDArray[np.floating], episode_start: NDArray[np.bool_] | bool | None
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], bool]:
        """Check a batch, size the rows to it; returns (batch (N, D), rows to restart, was it one row)."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[-1] != self.layout.size:
            raise ValueError(
                f"observation must have {self.layout.size} entries for {self.system.n_coils} coils, got shape {obs.shape}"
            )
        if not np.all(np.isfinite(batch)):
            raise ValueError("observation contains NaN or inf")
        n = len(batch)
        starts = (
            np.zeros(n, dtype=bool)
            if episode_start is None
            else np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        )
        if n != self._n_rows:  # new, after reset(), or another batch size
            if self._n_rows and not starts.all():
                raise ValueError(
                    f"batch of {n} observations, but the policy holds {self._n_rows} controllers: "
                    "call reset() or start every row's episode"
                )
            self._new_rows(n)
            self._n_rows = n
            self._pending = np.ones(n, dtype=bool)
        restart = starts | self._pending
        self._pending[:] = False
        return batch, restart, single

    def position_estimate(self) -> NDArray[np.float64] | None:
        """Each row's position estimate (N, 3) (m) after the last ``predict``, or None if it keeps none."""
        if not self._n_rows or not hasattr(self._controllers[0], "estimate"):
            return None
        return np.array([c.estimate[:3] for c in self._controllers])

    @property
    def controller(self) -> Any:
        """The first row's controller (diagnostics: estimate, desired force, allocation result)."""
        if not self._n_rows:
            raise RuntimeError("the policy has no controller yet: call predict() first")
        return self._controllers[0]


class PidSqpController:
    """One row of :class:`PidSqpPolicy` in Python: EKF -> PID force request -> allocation.

    ``reset(d)`` and ``act(d)`` take one decoded observation (``ObservationLayout.decode``);
    ``request`` and ``allocate`` are its two halves (a residual agent adds its correction between).
    """

    def __init__(self, policy: PidSqpPolicy) -> None:
        self.policy = policy
        m = policy.model
        gate = policy.gate_chi2 if policy.gate else None
        if policy.observer == "paper":
            self.ekf = EKF(m, policy.dt, gate=gate, max_rejections=policy.max_rejections)
        else:
            self.ekf = ScaleEKF(
                m,
                policy.dt,
                gate=gate,
                max_rejections=policy.max_rejections,
                scale_noise=policy.scale_noise,
                scale_std=policy.scale_std,
            )
        self.pid = PID(m, policy.dt, policy.bandwidth_hz)
        self.currents = np.zeros(policy.system.n_coils)
        self.success = True
        self.force_desired = np.zeros(3)
        self.result = None

    @property
    def estimate(self) -> NDArray[np.float64]:
        return self.ekf.x

    def reset(self, d: dict[str, NDArray[np.float64]]) -> None:
        p = self.policy
        self.currents = p.initial_currents(d["ref_pos"])
        self.ekf.reset(d["meas_pos"], d["currents"])
        self.pid.reset()
        self.success = True
        self._first = True

    def act(self, d: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """The currents (A) for one decoded observation ``d``: :meth:`request` then :meth:`allocate`."""
        return self.allocate(d, self.request(d))

    def request(self, d: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """Update the EKF with observation ``d`` and return the PID's force request (N)."""
        if self._first:
            self._first = False  # the reset observation seeds the filter; no update from it
        else:
            self.ekf.step(d["currents"], d["meas_pos"] if d["meas_fresh"] > 0.5 else None)
        x = self.ekf.x
        self.force_desired = self.pid.force(x[:3], x[3:6], d["ref_pos"], d["ref_vel"], integrate=self.success)
        return self.force_desired

    def allocate(self, d: dict[str, NDArray[np.float64]], force: NDArray[np.float64]) -> NDArray[np.float64]:
        """Currents (A) producing ``force`` (N) at the estimated position, by the policy's strategy."""
        p = self.policy
        x = self.ekf.x
        if p.strategy == "min-delta":
            ref = self.currents
        elif p.strategy == "min-power":
            ref = p.zeros
        else:
            ref = p.plan.at(float(d["time"]))
        if p.observer == "force-scale":
            force = force / x[6]  # the model's force that the estimated gain turns into the requested one
        self.result = p.allocator.solve(x[:3], force, reference=ref, initial=self.currents)
        self.success = self.result.success
        self.currents = self.result.currents
        return self.currents


class PidSqpPolicy(BatchedPolicy):
    """The paper's closed-loop controller: EKF observer, PID on position, SQP force inversion.

    :param system: coil system (the controller's nominal calibration)
    :param strategy: ``"min-delta"`` (I_r = previous currents, starting from the stiffest
        stable island at the start point, or see ``start``), ``"min-power"`` (I_r = 0) or ``"reference"``
        (I_r = the open-loop stable current plan, made at construction)
    :param trajectory: the trajectory the policy will be run on (name or Trajectory); needed by
        ``reference`` and used to precompute the start island
    :param bandwidth_hz: PID closed-loop bandwidth (Hz), 0.4 by default (fixed; see :mod:`baselines.pid`)
    :param force_convention: the force law the controller assumes
    :param gate: gate outlier measurements in the EKF
    :param control_hz: control rate (Hz)
    :param plan_margin: stability margin of the reference plan (N/m)
    :param compiled: run every row in one compiled loop (:mod:`baselines.compiled_controller`, the
        default) or one Python controller per row (the reference path, with per-row diagnostics)
    :param observer: ``"paper"`` (the paper's 6-state EKF, the default) or ``"force-scale"`` (a
        seventh state, the force gain s, estimated online; the allocator is asked for the requested
        force divided by s: :mod:`baselines.scale_ekf`)
    :param scale_noise: the force-scale observer's random-walk density q_s (1/s)
    :param scale_std: its prior standard deviation of s (s starts at 1)
    :param start: the currents an episode starts from (``min-delta`` and ``min-power``):
        ``"island"`` (the stiffest open-loop stable island at the start point, the paper's choice and
        the default) or ``"zero"`` (the first allocation then finds a low-power solution from its
        seeded restarts, which min-delta keeps following; on the nominal 5-coil cube it tracks ~11%
        better at under half the power: docs/baselines.md). The ``reference`` strategy starts from
        its plan.
    :param max_rejections: consecutive gated-out frames before the filter accepts the next one
        (default: 5 for ``paper``, 10 for ``force-scale``, which rides out longer outlier bursts:
        a re-acquisition is a step in the estimate that the loop turns into a force step)
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        strategy: str = "min-delta",
        trajectory: str | Trajectory | None = "cube",
        bandwidth_hz: float = 0.4,
        force_convention: str = "correct",
        gate: bool = True,
        gate_chi2: float = GATE_CHI2,
        control_hz: float = CONTROL_HZ,
        plan_margin: float = 5e-3,
        compiled: bool = True,
        observer: str = "paper",
        scale_noise: float = DEFAULT_SCALE_NOISE,
        scale_std: float = DEFAULT_SCALE_STD,
        max_rejections: int | None = None,
        start: str = "island",
    ) -> None:
        system = load_system(system)
        super().__init__(system, control_hz)
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; choose one of {list(STRATEGIES)}")
        if observer not in OBSERVERS:
            raise ValueError(f"unknown observer {observer!r}; choose one of {list(OBSERVERS)}")
        if start not in STARTS:
            raise ValueError(f"unknown start {start!r}; choose one of {list(STARTS)}")
        if start != "island" and strategy == "reference":
            raise ValueError(
                f"start={start!r} is for min-delta and min-power: the 'reference' strategy starts from its plan; "
                "use start='island'"
            )
        self.strategy = strategy
        self.observer = observer
        self.start = start
        for name, value, low in (("scale_noise", scale_noise, ">= 0"), ("scale_std", scale_std, "> 0")):
            ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
            if not (ok and np.isfinite(value) and (value >= 0 if low == ">= 0" else value > 0)):
                raise ValueError(f"{name} must be a finite number {low}, got {value!r}")
        self.scale_noise, self.scale_std = float(scale_noise), float(scale_std)
        self.max_rejections = check_max_rejections(
            MAX_REJECTIONS[observer] if max_rejections is None else max_rejections
        )
        self.model = NominalModel.paper(system, force_convention)
        self.dt = 1.0 / control_hz
        self.bandwidth_hz = bandwidth_hz
        self.gate = gate
        self.gate_chi2 = gate_chi2
        self.allocator = ForceAllocator(system, self.model.alpha, convention=force_convention)
        self.zeros = np.zeros(system.n_coils)
        self.trajectory = _trajectory(system, trajectory)
        self._islands: dict[tuple[float, ...], NDArray[np.float64]] = {}
        self.plan: CurrentPlan | None = None
        if strategy == "reference":
            if self.trajectory is None:
                raise ValueError(
                    "the 'reference' strategy plans ahead: give a 'cube' or 'hold' trajectory or a Trajectory"
                )
            self.plan = plan_open_loop(
                system, self.trajectory, self.model.alpha, self.model.weight, plan_margin, convention=force_convention
            )
        elif self.trajectory is not None and start == "island":
            self.initial_currents(self.trajectory.start)
        self.compiled = bool(compiled)
        self._rows: NDArray[np.void] | None = None
        self._batch: NDArray[np.float64] | None = None  # the batch of the last request(), until allocate()
        self._decoded_rows: list[dict[str, NDArray[np.float64]]] = []
        if self.compiled:
            self._settings, self._model_rec, self._template = self._compiled_settings()

    # ------------------------------------------------------------------ the compiled path
    def _compiled_settings(self) -> tuple[NDArray[np.void], NDArray[np.void], PidSqpController]:
        template = PidSqpController(self)  # the per-row controller whose settings the kernel copies
        ekf, pid, alloc = template.ekf, template.pid, self.allocator
        plan_t = self.plan.times if self.plan is not None else np.zeros(2)
        plan_i = self.plan.currents if self.plan is not None else np.zeros((2, self.system.n_coils))
        src = alloc.src
        self._plan_arrays = (np.ascontiguousarray(plan_t, dtype=float), np.ascontiguousarray(plan_i, dtype=float))
        st = np.zeros(1, settings_dtype(self.system.n_coils, len(src.positions), len(alloc.fallback_starts)))
        st["dt"], st["latency"], st["r"] = self.dt, ekf.latency, ekf.r
        st["gate"] = -1.0 if ekf.gate is None else ekf.gate
        st["max_rejections"], st["gains"] = ekf.max_rejections, pid.gains
        st["integral_bound"], st["force_limit"], st["error_limit"] = (
            pid._integral_bound,
            pid.force_limit,
            pid.error_limit,
        )
        st["weight"], st["drag"], st["alloc_scale"] = self.model.weight, self.model.drag, alloc.scale
        st["w"], st["lb"], st["ub"], st["max_iter"] = alloc.w, alloc.lb, alloc.ub, alloc.max_iter
        st["fallback"], st["strategy"] = alloc.fallback_starts, STRATEGY_CODES[self.strategy]
        st["src_pos"], st["src_mom"], st["src_coil"] = src.positions, src.moments, src.coil
        st["observer"], st["scale_noise"] = OBSERVER_CODES[self.observer], self.scale_noise
        st["limit"], st["centre"], st["obs_off"] = (
            self.system.current_limit,
            self.layout.centre,
            self.layout.core_offsets,
        )
        return st, ekf._model, template

    def _new_rows(self, n: int) -> None:
        if not self.compiled:
            super()._new_rows(n)
            return
        ekf = self._template.ekf
        self._rows = np.zeros(n, row_dtype(self.system.n_coils, ekf.latency, ekf.n_states))

    def _act(self, batch: NDArray[np.float64], restart: NDArray[np.bool_]) -> NDArray[np.float32]:
        if not self.compiled:
            return super()._act(batch, restart)
        self._restart_rows(batch, restart)
        out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
        step_rows(batch, out, self._rows, self._settings, self._model_rec, *self._plan_arrays)
        return out

    def _restart_rows(self, batch: NDArray[np.float64], restart: NDArray[np.bool_]) -> None:
        """Seed the compiled rows in ``restart`` from their start observation."""
        rows = self._rows
        assert rows is not None
        if restart.any():
            decoded = self.layout.decode(batch[restart])
            ekf = self._template.ekf
            for k, e in enumerate(np.nonzero(restart)[0]):
                ekf.reset(decoded["meas_pos"][k], decoded["currents"][k])
                r = rows[e : e + 1]
                r["x_d"], r["p_d"], r["i_d"] = ekf.x_d, ekf.p_d, ekf.i_d
                r["queued"] = ekf.latency
                r["queue"][0, : ekf.latency] = ekf.i_d
                r["x"], r["i_now"] = ekf.x, ekf.i_now
                r["rejections"], r["n_rejected"], r["integral"] = 0, 0, 0.0
                r["success"], r["first"] = True, True
                r["currents"] = self.initial_currents(decoded["ref_pos"][k])

    def request(
        self, observation: NDArray[np.floating], episode_start: NDArray[np.bool_] | bool | None = None
    ) -> NDArray[np.float64]:
        """The first half of ``predict``: update each row's EKF and return its PID force request (N, 3) (N).

        :meth:`allocate` completes the update; ``allocate(zeros)`` after ``request`` is ``predict``.
        A residual agent adds its correction in between.
        """
        batch, restart, _ = self._prepare(observation, episode_start)
        self._batch = batch
        if not self.compiled:
            decoded = self.layout.decode(batch)
            rows = [{name: value[k] for name, value in decoded.items()} for k in range(len(batch))]
            for k, row in enumerate(rows):
                if restart[k]:
                    self._controllers[k].reset(row)
                self._controllers[k].request(row)
            self._decoded_rows = rows
            return self.desired_force()
        self._restart_rows(batch, restart)
        request_rows(batch, self._rows, self._settings, self._model_rec)
        return self.desired_force()

    def allocate(self, extra_force: NDArray[np.floating]) -> NDArray[np.float32]:
        """Actions (N, n) allocating each row's last request plus ``extra_force`` (N, 3) (N)."""
        batch = self._batch
        if batch is None:
            raise RuntimeError("allocate() needs a request() first")
        extra = np.asarray(extra_force, dtype=np.float64).reshape(len(batch), 3)
        self._batch = None
        if not self.compiled:
            out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
            for k, row in enumerate(self._decoded_rows):
                ctrl = self._controllers[k]
                out[k] = currents_to_actions(
                    ctrl.allocate(row, ctrl.force_desired + extra[k]), self.system.current_limit
                )
            return out
        out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
        allocate_rows(batch, out, self._rows, self._settings, extra, *self._plan_arrays)
        return out

    def allocate_at(
        self, positions: NDArray[np.floating], forces: NDArray[np.floating], currents: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """The controller's allocator alone: currents for ``forces`` (N, 3) (N) at ``positions`` (N, 3)
        (m), closest to ``currents`` (N, n) (A, updated in place); returns each row's success."""
        if not self.compiled:
            raise RuntimeError("allocate_at runs the compiled allocator: build the policy with compiled=True")
        pos = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(forces, dtype=np.float64).reshape(-1, 3)
        if currents.shape != (len(pos), self.system.n_coils) or not currents.flags.c_contiguous:
            raise ValueError(f"currents must be a C-contiguous ({len(pos)}, {self.system.n_coils}) array")
        ok = np.zeros(len(pos), dtype=np.bool_)
        _allocate_at(pos, f, currents, ok, self._settings)
        return ok

    def state_estimate(self) -> NDArray[np.float64]:
        """Each row's EKF state (N, 6): position (m) and velocity (m/s), after the last update."""
        if not self.compiled:
            return np.array([c.estimate[:6] for c in self._controllers])
        assert self._rows is not None
        return self._rows["x"][:, :6].copy()

    def error_integral(self) -> NDArray[np.float64]:
        """Each row's PID integral of the position error, estimate - reference (N, 3) (m s), clamped
        where its force reaches the PID's ``integral_limit``, after the last update."""
        if not self.compiled:
            return np.array([c.pid.integral for c in self._controllers])
        assert self._rows is not None
        return self._rows["integral"].copy()

    def peek_request(
        self, observation: NDArray[np.floating], rows: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """What :meth:`request` would give rows ``rows`` for ``observation`` (len(rows), D), changing
        nothing: (force requests (M, 3) (N), EKF states (M, 6), error integrals (M, 3) (m s)).
        Compiled path only."""
        if not self.compiled or self._rows is None:
            raise RuntimeError("peek_request needs the compiled path and a request() first")
        batch = np.asarray(observation, dtype=np.float64).reshape(len(rows), -1)
        sub = self._rows[np.asarray(rows, dtype=np.int64)]  # a copy: the rows themselves are untouched
        request_rows(batch, sub, self._settings, self._model_rec)
        return sub["force_desired"].copy(), sub["x"][:, :6].copy(), sub["integral"].copy()

    def position_estimate(self) -> NDArray[np.float64] | None:
        """Each row's position estimate (N, 3) (m) after the last ``predict``."""
        if not self.compiled:
            return super().position_estimate()
        return None if self._rows is None or not self._n_rows else self._rows["x"][:, :3].copy()

    @property
    def controller(self) -> Any:
        """The first row's controller object (per-row path only: ``compiled=False``)."""
        if self.compiled:
            raise RuntimeError(
                "the compiled path keeps its rows' state in arrays, not controller objects: build the policy "
                "with compiled=False for per-row diagnostics, or use position_estimate(), desired_force() "
                "and rejected_measurements()"
            )
        return super().controller

    def desired_force(self) -> NDArray[np.float64]:
        """Each row's PID force request (N, 3) (N) at the last ``predict``."""
        if not self.compiled:
            return np.array([c.force_desired for c in self._controllers])
        assert self._rows is not None
        return self._rows["force_desired"].copy()

    def force_scale_estimate(self) -> NDArray[np.float64]:
        """Each row's estimated force gain s (N,) after the last update (1 for the paper's observer,
        which assumes the calibration's gain)."""
        if self.observer == "paper":
            return np.ones(self._n_rows)
        if not self.compiled:
            return np.array([c.ekf.scale for c in self._controllers])
        assert self._rows is not None
        return self._rows["x"][:, 6].copy()

    def rejected_measurements(self) -> NDArray[np.int64]:
        """Measurements each row's EKF has rejected as outliers since its episode started."""
        if not self.compiled:
            return np.array([c.ekf.n_rejected for c in self._controllers])
        assert self._rows is not None
        return self._rows["n_rejected"].copy()

    def initial_currents(self, position: NDArray[np.float64]) -> NDArray[np.float64]:
        """Currents (A) at the episode start: the plan's first (reference), zero (``start="zero"``) or the
        stiffest island at ``position`` (m)."""
        if self.plan is not None:
            return self.plan.at(0.0)
        if self.start == "zero":
            return self.zeros.copy()
        key = tuple(np.round(np.asarray(position) * 1e4).astype(int).tolist())  # 0.1 mm grid
        if key not in self._islands:
            islands = stable_islands(
                self.system, position, self.model.hover_force, self.model.alpha, self.model.force_convention
            )
            if not islands:
                raise ValueError(
                    f"no open-loop stable island at {np.round(np.asarray(position) * 1e3, 2).tolist()} mm to start from"
                )
            self._islands[key] = islands[0].currents
        return self._islands[key].copy()

    def _new_controller(self) -> PidSqpController:
        return PidSqpController(self)


class _OpenLoopController:
    def __init__(self, plan: CurrentPlan) -> None:
        self.plan = plan

    def reset(self, d: dict[str, NDArray[np.float64]]) -> None:
        pass

    def act(self, d: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        return self.plan.at(float(d["time"]))


class OpenLoopPolicy(BatchedPolicy):
    """The stable-island open-loop controller: plays the plan by time, ignores measurements.

    :param system: coil system; :param trajectory: name or Trajectory (planned at construction)
    :param margin: stability margin of the plan (N/m); :param weight: weight it assumes (N)
    :param control_hz: the control rate of the env it runs in (Hz; the plan itself is by time)
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        trajectory: str | Trajectory = "cube",
        margin: float = 5e-3,
        weight: float | None = None,
        force_convention: str = "correct",
        control_hz: float = CONTROL_HZ,
    ) -> None:
        system = load_system(system)
        super().__init__(system, control_hz)
        traj = _trajectory(system, trajectory)
        if traj is None:
            raise ValueError("the open-loop policy plans ahead: give a 'cube' or 'hold' trajectory or a Trajectory")
        self.model = NominalModel.paper(system, force_convention)
        self.trajectory = traj
        self.plan = plan_open_loop(
            system,
            traj,
            self.model.alpha,
            self.model.weight if weight is None else weight,
            margin,
            convention=force_convention,
        )

    def _new_controller(self) -> _OpenLoopController:
        return _OpenLoopController(self.plan)
