"""The paper's closed-loop controller as a policy: EKF observer, PID on position, SQP force inversion.

:class:`PidSqpPolicy` has Stable-Baselines3's ``predict()`` signature and reads
only the observation (decoded with :class:`eddy_gym.observation.ObservationLayout`),
so it runs unchanged in the env and on the rig.  Its three current-reference
strategies are the paper's: ``min-delta``, ``min-power``, ``reference``.  The
control law itself runs in the compiled kernels
(:class:`baselines.controller_rows.ControllerRows`), on all rows at once or row
by row.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.allocation import ForceAllocator
from baselines.batched_policy import BatchedPolicy
from baselines.controller_rows import ControllerRows
from baselines.ekf import DEFAULT_MAX_REJECTIONS as PAPER_MAX_REJECTIONS
from baselines.ekf import GATE_CHI2, check_max_rejections
from baselines.islands import stable_islands
from baselines.nominal import NominalModel
from baselines.pid_sqp_controller import PidSqpController
from baselines.planner import CurrentPlan, plan_open_loop, plannable_trajectory
from baselines.scale_ekf import DEFAULT_MAX_REJECTIONS as SCALE_MAX_REJECTIONS
from baselines.scale_ekf import DEFAULT_SCALE_NOISE, DEFAULT_SCALE_STD
from baselines.tuning import TUNING_NAMES, TUNINGS, LoopTuning, loop_tuning
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.tasks.trajectories import Trajectory

__all__ = ["PidSqpPolicy", "check_arguments", "STRATEGIES", "OBSERVERS", "STARTS", "TUNING_NAMES", "MAX_REJECTIONS"]

STRATEGIES = ("min-delta", "min-power", "reference")
"""The current references I_r: the previous currents, zero, or the open-loop stable plan."""
OBSERVERS = ("paper", "force-scale")
"""The observers: the paper's 6-state EKF, or one that also estimates the force gain."""
STARTS = ("island", "zero")
"""Where the allocation starts an episode (min-delta, min-power): the stiffest open-loop stable island
at the start point (the paper's), or zero currents (the first allocation then finds a low-power
solution, not open-loop stable at first, which min-delta carries on from)."""
MAX_REJECTIONS = {"paper": PAPER_MAX_REJECTIONS, "force-scale": SCALE_MAX_REJECTIONS}
"""Consecutive gated-out frames after which each observer accepts the next one (re-acquisition)."""


def _check_options(strategy: str, observer: str, start: str, scale_noise: float, scale_std: float) -> None:
    """A one-line ``ValueError`` for an unknown strategy, observer or start, a start the strategy does not
    take, or a force-scale noise density (1/s) or prior standard deviation out of range."""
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
    for name, value, low in (("scale_noise", scale_noise, ">= 0"), ("scale_std", scale_std, "> 0")):
        ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
        if not (ok and np.isfinite(value) and (value >= 0 if low == ">= 0" else value > 0)):
            raise ValueError(f"{name} must be a finite number {low}, got {value!r}")


_REFERENCE_NEEDS_A_PLAN = "the 'reference' strategy plans ahead: give a 'cube' or 'hold' trajectory or a Trajectory"


def check_arguments(
    system: str | CoilSystem, strategy: str, trajectory: str | Trajectory | None, observer: str = "paper",
    start: str = "island",
) -> None:  # fmt: skip
    """The one-line ``ValueError`` that :class:`PidSqpPolicy` would raise for these arguments, found
    without building it (no island search, no plan, nothing compiled): for commands that refuse bad
    arguments before they start compiling."""
    _check_options(strategy, observer, start, DEFAULT_SCALE_NOISE, DEFAULT_SCALE_STD)
    planned = plannable_trajectory(load_system(system), trajectory)  # refuses an unknown name, as the policy does
    if strategy == "reference" and planned is None:
        raise ValueError(_REFERENCE_NEEDS_A_PLAN)


class PidSqpPolicy(BatchedPolicy):
    """The paper's closed-loop controller: EKF observer, PID on position, SQP force inversion.

    :param system: coil system (the controller's nominal calibration)
    :param strategy: ``"min-delta"`` (I_r = previous currents, starting from the stiffest
        stable island at the start point, or see ``start``), ``"min-power"`` (I_r = 0) or ``"reference"``
        (I_r = the open-loop stable current plan, made at construction)
    :param trajectory: the trajectory the policy will be run on (name or Trajectory); needed by
        ``reference`` and used to precompute the start island
    :param bandwidth_hz: PID closed-loop bandwidth (Hz); None: the tuning's (0.4 Hz for ``paper``,
        see :mod:`baselines.pid`)
    :param force_convention: the force law the controller assumes
    :param gate: gate outlier measurements in the EKF
    :param control_hz: control rate (Hz)
    :param plan_margin: stability margin of the reference plan (N/m)
    :param compiled: run every row in one pass of the compiled kernels (:mod:`baselines.compiled_controller`,
        two calls per update; the default) or each row by its own call of the same kernels, a batch of one, with a controller
        object per row (:class:`baselines.pid_sqp_controller.PidSqpController`, for diagnostics)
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
    :param tuning: the filter's noise model and the PID's bandwidth: ``"paper"`` (the default) or
        ``"tuned"`` (for wide randomization: :mod:`baselines.tuning`), or a
        :class:`~baselines.tuning.LoopTuning`; ``bandwidth_hz``, when given, overrides its bandwidth
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        strategy: str = "min-delta",
        trajectory: str | Trajectory | None = "cube",
        bandwidth_hz: float | None = None,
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
        tuning: str | LoopTuning = "paper",
    ) -> None:
        system = load_system(system)
        super().__init__(system, control_hz)
        _check_options(strategy, observer, start, scale_noise, scale_std)
        self.strategy = strategy
        self.observer = observer
        self.start = start
        self.scale_noise, self.scale_std = float(scale_noise), float(scale_std)
        self.max_rejections = check_max_rejections(
            MAX_REJECTIONS[observer] if max_rejections is None else max_rejections
        )
        tuned = loop_tuning(tuning)
        if bandwidth_hz is not None:
            tuned = dataclasses.replace(tuned, bandwidth_hz=bandwidth_hz)
        self.tuning = tuned
        self.tuning_name = next((k for k, v in TUNINGS.items() if v == tuned), None) or tuned.describe()
        """``paper`` or ``tuned``, or the numbers of a tuning that has no name (what runs record)."""
        self.model = NominalModel.paper(system, force_convention, measurement_std=tuned.measurement_std)
        self.dt = 1.0 / control_hz
        self.bandwidth_hz = tuned.bandwidth_hz
        self.gate = gate
        self.gate_chi2 = gate_chi2
        self.allocator = ForceAllocator(system, self.model.alpha, convention=force_convention)
        self.zeros = np.zeros(system.n_coils)
        self.trajectory = plannable_trajectory(system, trajectory)
        self._islands: dict[tuple[float, ...], NDArray[np.float64]] = {}
        self.plan: CurrentPlan | None = None
        if strategy == "reference":
            if self.trajectory is None:
                raise ValueError(_REFERENCE_NEEDS_A_PLAN)
            self.plan = plan_open_loop(
                system, self.trajectory, self.model.alpha, self.model.weight, plan_margin, convention=force_convention
            )
        elif self.trajectory is not None and start == "island":
            self.initial_currents(self.trajectory.start)
        self.compiled = bool(compiled)
        self._state = ControllerRows(self)
        self._batch: NDArray[np.float64] | None = None  # the batch of the last request(), until allocate()

    @property
    def controller_rows(self) -> ControllerRows:
        """The rows the compiled kernels run on: their records, the settings and the kernels' calls."""
        return self._state

    def _new_rows(self, n: int) -> None:
        self._state.new(n)
        self._controllers = [] if self.compiled else [PidSqpController(self._state, k) for k in range(n)]

    def _act(self, batch: NDArray[np.float64], restart: NDArray[np.bool_]) -> NDArray[np.float32]:
        if self.compiled:
            self._state.restart(batch, restart)
            return self._state.step(batch)
        out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
        for k, ctrl in enumerate(self._controllers):
            if restart[k]:
                ctrl.reset(batch[k])
            out[k] = ctrl.act(batch[k])
        return out

    def request(
        self, observation: NDArray[np.floating], episode_start: NDArray[np.bool_] | bool | None = None
    ) -> NDArray[np.float64]:
        """The first half of ``predict``: update each row's EKF and return its PID force request (N, 3) (N).

        :meth:`allocate` completes the update; ``allocate(zeros)`` after ``request`` is ``predict``.
        A residual agent adds its correction in between.
        """
        batch, restart, _ = self._prepare(observation, episode_start)
        self._batch = batch
        if self.compiled:
            self._state.restart(batch, restart)
            self._state.request(batch)
        else:
            for k, ctrl in enumerate(self._controllers):
                if restart[k]:
                    ctrl.reset(batch[k])
                ctrl.request(batch[k])
        return self.desired_force()

    def allocate(self, extra_force: NDArray[np.floating]) -> NDArray[np.float32]:
        """Actions (N, n) allocating each row's last request plus ``extra_force`` (N, 3) (N)."""
        batch = self._batch
        if batch is None:
            raise RuntimeError("allocate() needs a request() first")
        extra = np.asarray(extra_force, dtype=np.float64).reshape(len(batch), 3)
        self._batch = None
        if self.compiled:
            return self._state.allocate(batch, extra)
        out = np.empty((len(batch), self.system.n_coils), dtype=np.float32)
        for k, ctrl in enumerate(self._controllers):
            out[k] = ctrl.allocate(batch[k], extra[k])
        return out

    def allocate_at(
        self, positions: NDArray[np.floating], forces: NDArray[np.floating], currents: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """The controller's allocator alone: currents for ``forces`` (N, 3) (N) at ``positions`` (N, 3)
        (m), closest to ``currents`` (N, n) (A, updated in place); returns each row's success."""
        pos = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(forces, dtype=np.float64).reshape(-1, 3)
        if currents.shape != (len(pos), self.system.n_coils) or not currents.flags.c_contiguous:
            raise ValueError(f"currents must be a C-contiguous ({len(pos)}, {self.system.n_coils}) array")
        return self._state.allocate_at(pos, f, currents)

    def peek_request(
        self, observation: NDArray[np.floating], rows: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """What :meth:`request` would give rows ``rows`` for ``observation`` (len(rows), D), changing
        nothing: (force requests (M, 3) (N), EKF states (M, 6), error integrals (M, 3) (m s), force gains
        (M, 2): :meth:`force_scale_estimate` and :meth:`force_scale_std` as they would be)."""
        if not self._n_rows:
            raise RuntimeError("peek_request needs a request() first")
        batch = np.asarray(observation, dtype=np.float64).reshape(len(rows), -1)
        return self._state.peek_request(batch, rows)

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

    def _field(self, name: str) -> NDArray[Any]:
        """A copy of every row's ``name`` in its state record (a field of ``row_dtype``)."""
        return self._state.rows[name].copy()

    def position_estimate(self) -> NDArray[np.float64] | None:
        """Each row's position estimate (N, 3) (m) after the last ``predict``, or None before the first."""
        return self._field("x")[:, :3] if self._n_rows else None

    def state_estimate(self) -> NDArray[np.float64]:
        """Each row's EKF state (N, 6): position (m) and velocity (m/s), after the last update."""
        return self._field("x")[:, :6]

    def error_integral(self) -> NDArray[np.float64]:
        """Each row's PID integral of the position error, estimate - reference (N, 3) (m s), clamped
        where its force reaches the PID's ``integral_limit``, after the last update."""
        return self._field("integral")

    def desired_force(self) -> NDArray[np.float64]:
        """Each row's PID force request (N, 3) (N) at the last ``predict``."""
        return self._field("force_desired")

    def force_scale_estimate(self) -> NDArray[np.float64]:
        """Each row's estimated force gain s (N,) after the last update (1 for the paper's observer,
        which assumes the calibration's gain)."""
        if self.observer == "paper":
            return np.ones(self._n_rows)
        return self._field("x")[:, 6]

    def force_scale_std(self) -> NDArray[np.float64]:
        """Each row's standard deviation of its force-gain estimate (N,), from the filter's covariance
        at its delayed time (0 for the paper's observer, which does not estimate the gain)."""
        if self.observer == "paper":
            return np.zeros(self._n_rows)
        return np.sqrt(np.maximum(self._field("p_d")[:, 6, 6], 0.0))

    def rejected_measurements(self) -> NDArray[np.int64]:
        """Measurements each row's EKF has rejected as outliers since its episode started."""
        return self._field("n_rejected")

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
                self.system,
                position,
                self.model.hover_force,
                self.model.alpha,
                self.model.force_convention,
                warm=False,  # a trial's start: a function of its position alone
            )
            if not islands:
                raise ValueError(
                    f"no open-loop stable island at {np.round(np.asarray(position) * 1e3, 2).tolist()} mm to start from"
                )
            self._islands[key] = islands[0].currents
        return self._islands[key].copy()
