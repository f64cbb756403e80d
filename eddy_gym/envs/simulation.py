"""`EddySimulation`: N water-bath trials stepped together; the one code path of both environments.

The single environment is an ``EddySimulation`` with N = 1; the batched vector
environment uses the same class with N >= 1.  The state lives in the named
groups of :mod:`eddy_gym.envs.state` (plant, episode parameters, sensors,
bookkeeping, constants); one control update is the compiled driver
:func:`eddy_gym.envs.stages.step`, which runs the stages in order (coil
targets, plant, weight drift, detections, delay line, tracker, switch
detector, lost check, reward, observation).  From :data:`PARALLEL_MIN_TRIALS` trials on, the
trials are split over numba's threads (:func:`eddy_gym.envs.stages.step_parallel`; the same
numbers to the last bit, whatever the thread count: ``NUMBA_NUM_THREADS=1`` keeps a process on
one core).

Randomness: each trial has its own ``numpy.random.Generator`` (the env's
``np_random``); a reset draws one fixed-size block of uniforms per trial
(:func:`eddy_gym.plant.randomization.reset_draws`, plus one camera frame), a step
draws a fixed block of numbers, so equal seeds give equal trials in either
environment.
"""

from __future__ import annotations

import functools
import importlib
import math
import sys
from dataclasses import dataclass
from typing import Any, NoReturn, cast

import numba
import numpy as np
from numpy.typing import NDArray

from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs import plant_info, stages
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.envs.state import MIN_DELAY_SLOTS, SimState
from eddy_gym.observation import CORE_FIELDS, ObservationLayout
from eddy_gym.physics import convention_factor, sphere_alpha
from eddy_gym.plant.actuators import ActuatorParams
from eddy_gym.plant.randomization import (
    DomainRandomization,
    EpisodeDraws,
    TrialVariation,
    domain_randomization,
    reset_draws,
    sample_episodes,
)
from eddy_gym.plant.rig import (
    FOUR_COIL_RIG,
    PLANTS,
    RigPlant,
    last_coil_strength,
    n_reset_uniforms,
    near_field_position,
    sample_rig,
)
from eddy_gym.plant.sample import SphereSample
from eddy_gym.plant.settings import check_plant_set, latency_frames_of
from eddy_gym.sensing.cameras import MAX_LATENCY_FRAMES, CameraArrays, CameraNoise, PinholeCamera, rig_cameras
from eddy_gym.tasks.metrics import SWING_FRACTION, SWING_WINDOW
from eddy_gym.tasks.trajectories import TRAJECTORIES, Trajectory, make_trajectory

__all__ = [
    "EddySimulation",
    "RewardWeights",
    "StepResult",
    "RANDOM_BLOCK",
    "PARALLEL_MIN_TRIALS",
    "INFO_KEYS",
    "RESET_OPTIONS",
    "compile_kernels",
]

RANDOM_BLOCK = 64
"""Updates' worth of uniforms drawn per Generator call."""

PARALLEL_MIN_TRIALS = 32
"""From this many trials on, a step runs on numba's threads (``numba.get_num_threads()``), where numba
has an OpenMP or TBB threading layer."""

INFO_KEYS = (
    "time",
    "position",
    "velocity",
    "reference",
    "reference_velocity",
    "currents",
    "currents_commanded",
    "force",
    "power",
    "coil_switch",
    "lost",
    "weight",
    "measurement",
    "camera_measurement",
    "measurement_time",
    "measurement_latency",
    "plant",
)
"""The keys of ``info``, single and batched (see :meth:`EddySimulation.trial_info`)."""

RESET_OPTIONS = ("currents", "start", "trajectory", "weight")
"""The keys ``reset(options=...)`` accepts."""

MAX_DURATION = 3600.0
"""Longest trajectory an episode follows (s); its reference table is precomputed."""


@dataclass(frozen=True)
class RewardWeights:
    """Reward ``r = -tracking * min(|e| / error_scale, error_cap) - power * I.I / (n I_max^2)
    - current_change * |dI|^2 / (n I_max^2)``, and on loss ``-loss_penalty`` minus the capped
    tracking cost of the remaining updates of the trajectory, at most ``loss_horizon`` of them.
    ``e`` is the true 3-D tracking error.

    The default horizon (100 updates) is the discount horizon ``1 / (1 - gamma)`` of
    ``gamma = 0.99``: for any discount up to that, losing costs more than holding the error cap
    for the rest of the episode, so losing is never the cheaper way out; and a loss costs at most
    1100, not tens of thousands, so a learner's return scale is not set by the rare loss alone.
    ``loss_horizon=math.inf`` charges every remaining update (undiscounted: losing is never
    cheaper than finishing).

    :param tracking: weight of the tracking error (per ``error_scale``)
    :param error_scale: error unit (m), 1 mm
    :param error_cap: largest per-step tracking cost (in error units)
    :param power: weight of the normalised power
    :param current_change: weight of the normalised squared current change per update
    :param loss_penalty: one-off penalty when the sample is lost
    :param loss_horizon: most remaining updates charged at the error cap on a loss (``inf``: all)
    """

    tracking: float = 1.0
    error_scale: float = 1e-3
    error_cap: float = 10.0
    power: float = 0.0
    current_change: float = 0.0
    loss_penalty: float = 100.0
    loss_horizon: float = 100.0

    def __post_init__(self) -> None:
        if not (isinstance(self.loss_horizon, (int, float)) and self.loss_horizon >= 0):
            raise ValueError(f"loss_horizon must be >= 0 updates (inf: all), got {self.loss_horizon!r}")
        for name in ("tracking", "error_scale", "error_cap", "power", "current_change", "loss_penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"reward weight {name} must be finite and >= 0, got {value!r}")
        if self.error_scale <= 0:
            raise ValueError(f"error_scale must be > 0 (m), got {self.error_scale!r}")

    def reward(
        self,
        error: NDArray[np.float64],
        commanded: NDArray[np.float64],
        previous: NDArray[np.float64],
        lost: NDArray[np.bool_],
        remaining: NDArray[np.int64],
        current_limit: float,
    ) -> NDArray[np.float64]:
        """The reward (numpy reference of the compiled stage).

        :param error: true 3-D tracking errors (N,) (m); :param commanded, previous: currents (N, n) (A)
        :param lost: (N,); :param remaining: updates left in the trajectory (N,)
        """
        n_i2 = commanded.shape[-1] * current_limit**2
        err = np.where(np.isfinite(error), np.asarray(error) / self.error_scale, self.error_cap)
        r = (
            -self.tracking * np.minimum(err, self.error_cap)
            - self.power * np.sum(commanded**2, axis=-1) / n_i2
            - self.current_change * np.sum((commanded - previous) ** 2, axis=-1) / n_i2
        )
        charged = np.minimum(np.maximum(remaining, 0), self.loss_horizon)
        penalty = self.loss_penalty + self.tracking * self.error_cap * charged
        return np.where(lost, r - penalty, r)


@dataclass
class StepResult:
    obs: NDArray[np.float32]
    reward: NDArray[np.float64]
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]


class _UniformBlocks:
    """Each trial's uniforms for the next updates, drawn ``RANDOM_BLOCK`` updates at a time
    (one Generator call per block, not per update).  The compiled step reads ``block[e, pos[e]]``
    and moves ``pos[e]`` on; :meth:`refill` draws a new block for the trials about to update
    whose block is used up, right before that update (so the draws interleave with a trial's
    reset draws exactly as they always have)."""

    def __init__(self, n: int, width: int) -> None:
        self.block = np.zeros((n, RANDOM_BLOCK, width))
        self.pos = np.full(n, RANDOM_BLOCK, dtype=np.int64)
        self.used_up = True
        """Whether some trial's block may be used up (checked only then)."""

    def restart(self, rows: NDArray[np.int64]) -> None:
        """A new episode starts a new block."""
        self.pos[rows] = RANDOM_BLOCK
        self.used_up = True

    def refill(self, active: NDArray[np.bool_] | None, rngs: list[np.random.Generator]) -> None:
        """New blocks for the trials in ``active`` (None: all) whose block is used up."""
        if not self.used_up:
            return
        empty = self.pos >= RANDOM_BLOCK
        if active is not None:
            empty &= active
        for i in np.nonzero(empty)[0]:
            self.block[i] = rngs[i].random(self.block.shape[1:])
            self.pos[i] = 0


class EddySimulation:
    """N independent trials of the sphere in the water bath.

    :param system: coil system (name, path or :class:`CoilSystem`)
    :param n_envs: number of parallel trials
    :param trajectory: ``"cube"``, ``"hold"``, ``"random"`` or a :class:`Trajectory`
    :param trajectory_kwargs: keyword arguments of the trajectory factory
    :param randomize: domain randomization: False, True or ``"default"``, ``"wide"``, or a
        :class:`DomainRandomization`
    :param control_hz: control rate (Hz)
    :param substeps: RK4 steps per control period
    :param sample, actuator, camera_noise, trial: nominal settings
    :param cameras: camera models (default: the rig's three)
    :param force_convention: the plant's force law, ``"correct"`` or ``"paper"``
    :param reward: :class:`RewardWeights`, or a dict of its fields (as in a YAML config)
    :param plant: ``"nominal"`` (the default), ``"rig"`` (the rig-realistic plant,
        :mod:`eddy_gym.plant.rig`, with its documented error sources) or a :class:`RigPlant`;
        the rig plant has its own per-trial ranges and does not combine with ``randomize``
    :param plant_set: parameters fixed exactly in every trial, their variation off
        (:mod:`eddy_gym.plant.settings`: ``force_scale``, ``weight_N``, ``drag_scale``, ``lag_s``,
        ``latency_s``, ``slew_A_per_s``, ``pixel_std_px``)
    :param privileged: append each trial's true plant parameters to the observation, normalised
        (:mod:`eddy_gym.envs.plant_info`; fields ``plant_<key>``), for teachers and critics in
        training. A rig has no such input: a model that needs it runs only here.
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        n_envs: int = 1,
        trajectory: str | Trajectory = "cube",
        trajectory_kwargs: dict[str, Any] | None = None,
        randomize: bool | str | DomainRandomization = False,
        control_hz: float = CONTROL_HZ,
        substeps: int = 2,
        sample: SphereSample | None = None,
        actuator: ActuatorParams | None = None,
        camera_noise: CameraNoise | None = None,
        trial: TrialVariation | None = None,
        cameras: list[PinholeCamera] | None = None,
        force_convention: str = "correct",
        reward: RewardWeights | dict[str, float] | None = None,
        plant: str | RigPlant = "nominal",
        plant_set: dict[str, float] | None = None,
        privileged: bool = False,
    ) -> None:
        if not isinstance(privileged, bool):
            raise ValueError(f"privileged must be true or false, got {privileged!r}")
        self.system = load_system(system)
        workspace = self.system.workspace
        if workspace is None:
            raise ValueError(f"system {self.system.name!r} has no workspace; add Workspace_Dimensions to its file")
        self.workspace: NDArray[np.float64] = workspace
        """The workspace box [[xmin, xmax], [ymin, ymax], [zmin, zmax]] (m)."""
        radius = (sample or SphereSample()).radius
        span = self.workspace[:, 1] - self.workspace[:, 0]
        if np.any(span <= 2.0 * radius):
            raise ValueError(
                f"system {self.system.name!r}: its workspace {np.round(span * 1e3, 2).tolist()} mm is too small for "
                f"a sphere of radius {radius * 1e3:g} mm (each side must exceed the diameter)"
            )
        _check_count("n_envs", n_envs, 1, 1 << 20)
        _check_count("substeps", substeps, 1, 1000)
        if isinstance(control_hz, bool) or not (
            isinstance(control_hz, (int, float, np.integer, np.floating))
            and math.isfinite(control_hz)
            and 0 < control_hz <= 10_000
        ):
            raise ValueError(f"control_hz must be finite and in (0, 10000] Hz, got {control_hz!r}")
        self.force_factor = convention_factor(force_convention)
        self.force_convention = force_convention
        _check_trajectory(trajectory)
        self.n = int(n_envs)
        self.dt = 1.0 / control_hz
        self.control_hz = float(control_hz)
        self.substeps = int(substeps)
        self.sample = sample or SphereSample()
        self.actuator = actuator or ActuatorParams()
        self.camera_noise = camera_noise or CameraNoise()
        self.trial = trial or TrialVariation()
        self.rig = _rig_plant(plant, self.system.n_coils)
        self.plant_name = "nominal" if self.rig is None else "rig"
        self.plant_set = check_plant_set(plant_set)
        self._latency_set = (
            latency_frames_of(self.plant_set["latency_s"], self.control_hz) if "latency_s" in self.plant_set else None
        )
        if self.rig is not None:
            if randomize is not False and randomize is not None:
                raise ValueError(
                    f"plant='rig' has its own per-trial ranges and does not combine with randomize={randomize!r}; "
                    "use one or the other"
                )
            self.domain: DomainRandomization | None = self.rig.domain(self.sample.radius, self.sample.weight)
            self.trial = TrialVariation(
                weight_spread=self.rig.weight_spread,
                weight_drift=self.rig.weight_drift,
                drift_time=self.trial.drift_time,
                start_radius=self.trial.start_radius,
            )
        else:
            self.domain = domain_randomization(randomize)
        self.reward_weights = _reward_weights(reward)
        self.cameras = cameras if cameras is not None else rig_cameras(self.workspace)
        self.cam = CameraArrays.of(self.cameras)
        self.limit = self.system.current_limit
        self.privileged = privileged
        core = ObservationLayout.of(self.system)
        self.layout = core.with_extras(plant_info.observation_fields()) if privileged else core
        self.trajectory_spec = trajectory
        self.trajectory_kwargs = dict(trajectory_kwargs or {})

        n, nc, ns = self.n, self.system.n_coils, len(self.system.source_positions)
        # the true field has one source more than the calibration: the rig plant's near-field source of
        # the last coil. Without one it has zero moment and sits on the last coil's first dipole, where
        # the sphere never is (a calibration's source is outside the workspace on some axis), so every
        # sum is unchanged bit for bit
        last = self.system.source_coil == nc - 1
        self._near_field_at = (
            near_field_position(self.system.source_positions[last], self.workspace, self.rig.near_field_depth)
            if self.rig is not None and self.rig.near_field_strength > 0
            else self.system.source_positions[last][0].copy()
        )
        self._near_field_scale = last_coil_strength(self.system.source_moments, self.system.source_coil)
        self._calibrated_moments = np.vstack([self.system.source_moments, np.zeros((1, 3))])
        lmax = self.camera_noise.latency_frames if self.domain is None else self.domain.latency_frames[1]
        if self._latency_set is not None:
            if self._latency_set > MAX_LATENCY_FRAMES:
                raise ValueError(
                    f"plant parameter latency_s = {self.plant_set['latency_s']!r} is {self._latency_set} control "
                    f"periods; at most {MAX_LATENCY_FRAMES} are allowed"
                )
            lmax = self._latency_set
        window = max(1, int(round(SWING_WINDOW / self.dt)))
        self.n_rand = stages.n_uniforms(len(self.cameras), rig=self.rig is not None)
        self.n_reset = reset_draws(nc, ns)
        ns += 1
        self.n_rig_reset = 0 if self.rig is None else n_reset_uniforms(len(self.cameras))
        n_buffer = max(int(lmax) + 1, MIN_DELAY_SLOTS)
        self.state = SimState.allocate(n, nc, ns, n_buffer, window, len(self.cameras), len(CORE_FIELDS))
        self.plant, self.episode = self.state.plant, self.state.episode
        self.sensors, self.book, self.const = self.state.sensors, self.state.book, self.state.const
        self._drift_decay = math.exp(-self.dt / self.trial.drift_time)
        self._fill_constants()
        self._blocks = _UniformBlocks(n, self.n_rand)
        self._alpha_nominal = float(sphere_alpha(self.sample.radius, self.sample.conductivity, self.system.frequency))
        self._obs = np.zeros((n, self.layout.size), dtype=np.float32)
        self._plant_table = np.zeros((n, len(plant_info.PLANT_KEYS)))
        self._plant_dicts: list[dict[str, float] | None] = [None] * n
        self._views = self._field_views()
        self._all = np.ones(n, dtype=bool)
        self._rows = np.arange(n)
        # a probe trajectory fixes the episode length (random paths all share the duration)
        self._set_trajectory(self._make_trajectory(np.random.default_rng(0)))
        self.ref_pos, self.ref_vel = self.reference()

    def _fill_constants(self) -> None:
        c, w, s = self.const, self.reward_weights, self.sample
        c["dt"], c["n_sub"], c["mu"], c["rho"] = self.dt, self.substeps, s.viscosity, s.fluid_density
        c["box_lo"], c["box_hi"] = self.workspace[:, 0], self.workspace[:, 1]
        c["drift_decay"] = self._drift_decay
        c["switch_threshold"] = SWING_FRACTION * self.limit
        c["w_track"], c["err_scale"], c["err_cap"] = w.tracking, w.error_scale, w.error_cap
        c["w_power"], c["w_delta"], c["loss_penalty"] = w.power, w.current_change, w.loss_penalty
        c["loss_horizon"] = w.loss_horizon
        c["n_i2"], c["limit"] = self.system.n_coils * self.limit**2, self.limit
        c["projections"], c["sizes"] = self.cam.projections, self.cam.sizes
        c["src_coil"] = np.append(self.system.source_coil, self.system.n_coils - 1)
        c["obs_off"], c["centre"] = self.layout.core_offsets, self.layout.centre
        c["identity_coupling"] = True
        rig = self.rig
        c["rig"] = rig is not None
        if rig is not None:
            c["bias_decay"] = math.exp(-self.dt / rig.bias_time)
            c["flow_decay"] = math.exp(-self.dt / rig.flow_time)
            c["flow_noise"] = rig.flow_std * math.sqrt(1.0 - c["flow_decay"][0] ** 2)
            c["burst_lo"], c["burst_hi"], c["burst_std"] = rig.burst_frames[0], rig.burst_frames[1], rig.outlier_std

    # ------------------------------------------------------------------ state views (SI)
    @property
    def t(self) -> NDArray[np.float64]:
        """Time since each trial's episode start (s), (N,)."""
        return self.plant["t"]

    @property
    def k(self) -> NDArray[np.int64]:
        """Control updates since each trial's episode start, (N,)."""
        return self.plant["k"]

    @property
    def pos(self) -> NDArray[np.float64]:
        """True positions (N, 3) (m)."""
        return self.plant["pos"]

    @property
    def vel(self) -> NDArray[np.float64]:
        """True velocities (N, 3) (m/s)."""
        return self.plant["vel"]

    @property
    def cur(self) -> NDArray[np.float64]:
        """Actual coil currents (N, n) (A)."""
        return self.plant["cur"]

    @property
    def cmd(self) -> NDArray[np.float64]:
        """Last commanded currents (N, n) (A)."""
        return self.plant["cmd"]

    @property
    def lost(self) -> NDArray[np.bool_]:
        return self.plant["lost"]

    @property
    def radius(self) -> NDArray[np.float64]:
        return self.episode["radius"]

    @property
    def force(self) -> NDArray[np.float64]:
        """Magnetic force at each trial's current state (N, 3) (N)."""
        return self.plant["force"]

    def episode_record(self, i: int) -> dict[str, Any]:
        """Trial ``i``'s episode parameters by name (true values, SI; see :mod:`eddy_gym.envs.state`)."""
        rec = self.episode[i]
        return {
            name: np.array(rec[name]) if rec[name].ndim else rec[name].item() for name in self.episode.dtype.names or ()
        }

    # ------------------------------------------------------------------ trajectories
    @property
    def _is_random(self) -> bool:
        return self.trajectory_spec == "random"

    def _make_trajectory(self, rng: np.random.Generator) -> Trajectory:
        spec = self.trajectory_spec
        if isinstance(spec, Trajectory):
            return spec
        for key, value in self.trajectory_kwargs.items():
            arr = np.asarray(value) if isinstance(value, (int, float, list, tuple, np.ndarray)) else None
            if arr is not None and arr.dtype.kind in "fi" and not np.all(np.isfinite(arr)):
                raise ValueError(f"trajectory_kwargs[{key!r}] must be finite, got {value!r}")
        try:
            return make_trajectory(spec, self.workspace, rng=rng, **self.trajectory_kwargs)
        except TypeError as exc:
            raise ValueError(
                f"trajectory {spec!r} does not take trajectory_kwargs {self.trajectory_kwargs!r}: {exc}"
            ) from None

    def _table(self, traj: Trajectory) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        times = np.arange(self.max_steps + 1) * self.dt
        return traj.sample(times)

    def trajectory(self, i: int = 0) -> Trajectory:
        """The trajectory trial ``i`` follows."""
        return self._trajectories[i]

    def reference(self, k: NDArray[np.int64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Reference position and velocity (N, 3) at update ``k`` (default: each trial's current one)."""
        k = np.minimum(self.plant["k"] if k is None else k, self.max_steps)
        pos, vel = self._ref_tables
        rows = 0 if pos.shape[0] == 1 else self._rows
        return pos[rows, k], vel[rows, k]

    def _set_trajectory(self, probe: Trajectory) -> None:
        """Fix the episode length and reference tables from a (probe) trajectory."""
        if not (math.isfinite(probe.duration) and 0 < probe.duration <= MAX_DURATION):
            raise ValueError(f"trajectory duration must be in (0, {MAX_DURATION:g}] s, got {probe.duration!r}")
        self.max_steps = max(1, int(round(probe.duration * self.control_hz)))
        self.const["max_steps"] = self.max_steps
        self._trajectories = [probe] * self.n
        # the reference tables (1 or N, T, 3), m and m/s: one shared by every trial, or one per trial
        # (random paths, filled at each reset); the compiled step reads them too
        if self._is_random:
            self._ref_tables = (np.zeros((self.n, self.max_steps + 1, 3)), np.zeros((self.n, self.max_steps + 1, 3)))
        else:
            pos, vel = self._table(probe)
            self._ref_tables = (np.ascontiguousarray(pos[None]), np.ascontiguousarray(vel[None]))

    # ------------------------------------------------------------------ reset
    def reset(
        self, mask: NDArray[np.bool_], rngs: list[np.random.Generator], options: dict[str, Any] | None = None
    ) -> StepResult:
        """Start new episodes for the trials in ``mask``; returns the full batch's observation.

        :param options: ``start`` (m), ``trajectory`` (name or Trajectory; every trial at once),
            ``currents`` (A, actual and commanded at t = 0), ``weight`` (true nominal weight, N)
        :raises ValueError: for an unknown, non-finite or out-of-range option
        """
        options = self._check_options(dict(options or {}), mask)
        if "trajectory" in options:
            self.trajectory_spec = options["trajectory"]
            self._set_trajectory(self._make_trajectory(rngs[0]))
        rows = np.nonzero(mask)[0]
        if len(rows):
            self._reset_rows(rows, rngs, options)
        self.const["identity_coupling"] = bool(np.all(self.episode["coupling"] == np.eye(self.system.n_coils)))
        self.ref_pos, self.ref_vel = self.reference()
        stages.observe(self.plant, self.sensors, self.const, self.ref_pos, self.ref_vel, self._obs)
        self.book["switch"][mask] = False
        return StepResult(self._obs.copy(), np.zeros(self.n), np.zeros(self.n, bool), np.zeros(self.n, bool))

    def _check_options(self, options: dict[str, Any], mask: NDArray[np.bool_]) -> dict[str, Any]:
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: {list(RESET_OPTIONS)}")
        if "trajectory" in options:
            _check_trajectory(options["trajectory"])
            if not np.all(mask):
                raise ValueError("reset(options={'trajectory': ...}) must reset every trial at once")
        if "start" in options:
            start = _float_array(options["start"])
            if start is None or start.shape != (3,) or not np.all(np.isfinite(start)):
                raise ValueError(f"reset option 'start' must be a finite 3-vector (m), got {options['start']!r}")
            options["start"] = start
        if "weight" in options:
            w: Any = options["weight"]
            if not (
                isinstance(w, (int, float, np.floating, np.integer)) and math.isfinite(w) and abs(cast(float, w)) <= 1.0
            ):
                raise ValueError(f"reset option 'weight' must be a finite weight within +-1 N, got {w!r}")
            options["weight"] = float(w)
        if "currents" in options:
            cur = _float_array(options["currents"])
            n = self.system.n_coils
            if cur is None or cur.shape != (n,) or not np.all(np.isfinite(cur)) or np.any(np.abs(cur) > self.limit):
                raise ValueError(
                    f"reset option 'currents' must be {n} finite values within +-{self.limit:g} A, got {options['currents']!r}"
                )
            options["currents"] = cur
        return options

    def _reset_rows(self, rows: NDArray[np.int64], rngs: list[np.random.Generator], options: dict[str, Any]) -> None:
        """Draw and install new episodes for ``rows`` (vectorised over the rows)."""
        if self._is_random:
            for i in rows:
                traj = self._make_trajectory(rngs[i])
                self._trajectories[i] = traj
                self._ref_tables[0][i], self._ref_tables[1][i] = self._table(traj)
        u = np.stack([rngs[i].random(self.n_reset + self.n_rand + self.n_rig_reset) for i in rows])
        d = sample_episodes(
            u[:, : self.n_reset], self.system, self.sample, self.actuator, self.camera_noise, self.trial, self.domain
        )
        rig = None if self.rig is None else sample_rig(u[:, self.n_reset + self.n_rand :], self.rig, len(self.cameras))
        if rig is not None:
            d.slew = rig.slew
        self._apply_plant_set(d)
        if "start" in options:
            start = assumed = np.broadcast_to(options["start"], (len(rows), 3))
        else:
            assumed = np.stack([self._trajectories[i].start for i in rows])  # where the sample is put
            start = assumed + d.start_offset
        margin = d.radius[:, None]
        bad = np.any(start - margin <= self.const["box_lo"][0], axis=1) | np.any(
            start + margin >= self.const["box_hi"][0], axis=1
        )
        if bad.any():
            first = start[np.argmax(bad)]
            raise ValueError(
                f"start {np.round(first * 1e3, 2).tolist()} mm leaves less than one radius to a workspace face"
            )
        nominal = np.full(len(rows), options["weight"]) if "weight" in options else d.weight_nominal
        drift = np.zeros_like(nominal) if "weight_N" in self.plant_set else self.trial.weight_drift * np.abs(nominal)
        weight = nominal + drift * d.drift_normal  # the drift's stationary distribution
        currents = options.get("currents", np.zeros(self.system.n_coils))
        alpha = (
            self._alpha_nominal
            if self.domain is None
            else sphere_alpha(d.radius, self.sample.conductivity, self.system.frequency)
        )
        drift_std = drift * math.sqrt(1.0 - self._drift_decay**2)

        pl = self.plant
        pl["t"][rows], pl["k"][rows] = 0.0, 0
        pl["pos"][rows], pl["vel"][rows] = start, 0.0
        pl["cur"][rows] = pl["cmd"][rows] = pl["target"][rows] = currents
        pl["force"][rows], pl["weight"][rows] = 0.0, weight
        pl["flow"][rows] = 0.0 if rig is None else rig.flow
        pl["contact"][rows], pl["lost"][rows] = False, False
        ep = self.episode
        ep["weight_nominal"][rows], ep["drift_std"][rows] = nominal, drift_std
        ep["radius"][rows], ep["mass"][rows], ep["drag_scale"][rows] = d.radius, d.mass, d.drag_scale
        ep["scale"][rows] = np.asarray(alpha) * self.force_factor * d.force_scale
        ep["lag"][rows], ep["slew"][rows], ep["coupling"][rows] = d.lag, d.slew, d.coupling
        ep["src_pos"][rows, :-1], ep["src_mom"][rows, :-1] = d.source_positions, d.source_moments
        ep["src_pos"][rows, -1] = self._near_field_at
        ep["src_mom"][rows, -1] = 0.0 if rig is None else self._near_field_scale * rig.near_field
        ep["pixel_std"][rows], ep["dropout"][rows], ep["outlier"][rows] = d.pixel_std, d.dropout, d.outlier
        ep["outlier_std"][rows], ep["latency_frames"][rows] = d.outlier_std, d.latency_frames
        ep["weight_ramp"][rows] = 0.0 if rig is None or "weight_N" in self.plant_set else rig.weight_ramp
        ep["bias_std"][rows] = 0.0 if rig is None else rig.bias_std
        ep["burst_p"][rows] = 0.0 if rig is None else rig.burst_p
        sn = self.sensors
        sn["bias"][rows] = 0.0 if rig is None else rig.bias
        sn["burst_left"][rows], sn["burst_off"][rows] = 0, 0.0
        bk = self.book
        bk["switch_hist"][rows], bk["switch_count"][rows], bk["switch"][rows] = 0.0, 0, False
        bk["reward"][rows], bk["terminated"][rows], bk["truncated"][rows] = 0.0, False, False
        stages.start_sensors(
            rows, np.ascontiguousarray(u[:, self.n_reset : self.n_reset + self.n_rand]), np.ascontiguousarray(assumed),
            pl, ep, self.sensors, self.const,
        )  # fmt: skip
        self._plant_table[rows] = plant_info.plant_parameters(
            ep[rows], np.broadcast_to(alpha, (len(rows),)), self._alpha_nominal, self.force_factor, self.dt,
            self._calibrated_moments,
        )  # fmt: skip
        for i in rows:
            self._plant_dicts[i] = None
        if self.privileged:  # constant over the episode: the compiled steps fill only the core fields
            table = self._plant_table[rows]
            obs = self._obs[rows]
            self.layout.fill_extras(obs, {f"plant_{k}": table[:, j] for j, k in enumerate(plant_info.PLANT_KEYS)})
            self._obs[rows] = obs
        self._blocks.restart(rows)

    def _apply_plant_set(self, d: EpisodeDraws) -> None:
        """Fix the ``plant_set`` parameters in the episodes' draws (in place)."""
        for key, value in self.plant_set.items():
            name = _DRAW_OF_PARAMETER[key]
            setattr(d, name, np.full_like(getattr(d, name), self._latency_set if key == "latency_s" else value))

    # ------------------------------------------------------------------ step
    def step(
        self, actions: NDArray[np.floating], rngs: list[np.random.Generator], active: NDArray[np.bool_] | None = None
    ) -> StepResult:
        """Advance every trial (or those in ``active``) one control update.

        :param actions: (N, n) in [-1, 1] (clipped), scaled by the current limit
        :param rngs: one Generator per trial
        :param active: trials to advance (the others keep their state and draw nothing)
        """
        a = np.ascontiguousarray(actions, dtype=float)
        if a.shape != (self.n, self.system.n_coils):
            raise ValueError(f"actions must have shape ({self.n}, {self.system.n_coils}), got {a.shape}")
        run = self._all if active is None else np.asarray(active, dtype=bool)
        blocks = self._blocks
        if blocks.used_up and not np.isfinite(a).all():  # before the refill draws: a refused step draws nothing
            self._refuse(a)
        blocks.refill(None if active is None else run, rngs)
        ref_pos, ref_vel = np.empty((self.n, 3)), np.empty((self.n, 3))
        args = (
            run, a, blocks.block, blocks.pos, *self._ref_tables, self.plant, self.episode, self.sensors, self.book,
            self.const, self._obs, ref_pos, ref_vel,
        )  # fmt: skip
        used_up = _step_on_threads(args) if self.n >= PARALLEL_MIN_TRIALS else stages.step(*args)
        if used_up < 0:
            self._refuse(a)
        blocks.used_up = used_up > 0
        self.ref_pos, self.ref_vel = ref_pos, ref_vel
        v = self._views
        return StepResult(self._obs.copy(), v["reward"].copy(), v["terminated"].copy(), v["truncated"].copy())

    @staticmethod
    def _refuse(a: NDArray[np.float64]) -> NoReturn:
        bad = np.argwhere(~np.isfinite(a))[:3].tolist()
        raise ValueError(
            f"actions must be finite; got {a[~np.isfinite(a)][:3].tolist()} at indices {bad}; allowed: [-1, 1] (clipped)"
        )

    # ------------------------------------------------------------------ info
    def _field_views(self) -> dict[str, NDArray[Any]]:
        """Views (N, ...) of the state fields that ``info`` reads (the state arrays never move)."""
        pl, s, bk = self.plant, self.sensors, self.book
        names = {
            "time": pl["t"], "position": pl["pos"], "velocity": pl["vel"], "currents": pl["cur"],
            "currents_commanded": pl["cmd"], "force": pl["force"], "coil_switch": bk["switch"], "lost": pl["lost"],
            "weight": pl["weight"], "measurement": s["last"], "camera_measurement": s["delivered"],
            "measurement_time": s["last_t"], "age": s["age"], "latency_frames": self.episode["latency_frames"],
            "reward": bk["reward"], "terminated": bk["terminated"], "truncated": bk["truncated"],
        }  # fmt: skip
        return names

    def _info_views(self) -> dict[str, NDArray[Any]]:
        v = self._views
        cmd = v["currents_commanded"]
        views = {
            **v,
            "reference": self.ref_pos,
            "reference_velocity": self.ref_vel,
            "power": np.einsum("ij,ij->i", cmd, cmd),
            "measurement_latency": v["age"] + v["latency_frames"] * self.dt,
        }
        return {key: views[key] for key in INFO_KEYS if key != "plant"}

    def batch_info(self) -> dict[str, Any]:
        """The ``info`` of every trial as arrays (leading dimension N); keys :data:`INFO_KEYS`
        (``plant``: a dict of arrays (N,), :data:`~eddy_gym.envs.plant_info.PLANT_KEYS`)."""
        out: dict[str, Any] = {key: np.array(value) for key, value in self._info_views().items()}
        out["plant"] = {key: self._plant_table[:, j].copy() for j, key in enumerate(plant_info.PLANT_KEYS)}
        return out

    def trial_info(self, i: int) -> dict[str, Any]:
        """The ``info`` of trial ``i`` (keys :data:`INFO_KEYS`): time (s), true position (m) and
        velocity (m/s), reference (m, m/s), actual and commanded currents (A), magnetic force (N),
        power I.I (A^2), coil-switch flag, lost flag, true weight (N), the last valid measurement
        (m), ``camera_measurement``, the triangulated position delivered at this update (m,
        NaN where none arrived), ``measurement_time``, the time the last valid measurement stands
        for (s: the update that delivered it, as :meth:`eddy_gym.observation.Observer.observe`'s
        ``measured_at``), ``measurement_latency``, the age of the last valid measurement
        since its capture (s: the time since it arrived plus the camera latency), and ``plant``, the
        trial's true plant parameters (a dict of floats: :mod:`eddy_gym.envs.plant_info`)."""
        v = self._views
        cmd = v["currents_commanded"][i]
        out: dict[str, Any] = {
            "time": float(v["time"][i]),
            "position": v["position"][i].copy(),
            "velocity": v["velocity"][i].copy(),
            "reference": self.ref_pos[i].copy(),
            "reference_velocity": self.ref_vel[i].copy(),
            "currents": v["currents"][i].copy(),
            "currents_commanded": cmd.copy(),
            "force": v["force"][i].copy(),
            "power": float(np.einsum("j,j->", cmd, cmd)),  # the batch's einsum row by row, to the last bit
            "coil_switch": bool(v["coil_switch"][i]),
            "lost": bool(v["lost"][i]),
            "weight": float(v["weight"][i]),
            "measurement": v["measurement"][i].copy(),
            "camera_measurement": v["camera_measurement"][i].copy(),
            "measurement_time": float(v["measurement_time"][i]),
            "measurement_latency": float(v["age"][i] + v["latency_frames"][i] * self.dt),
        }
        plant = self._plant_dicts[i]
        if plant is None:  # the parameters are constant over an episode: one dict per episode, copied
            plant = self._plant_dicts[i] = dict(zip(plant_info.PLANT_KEYS, self._plant_table[i].tolist()))
        out["plant"] = dict(plant)
        return out


_DRAW_OF_PARAMETER = {
    "force_scale": "force_scale",
    "weight_N": "weight_nominal",
    "drag_scale": "drag_scale",
    "lag_s": "lag",
    "latency_s": "latency_frames",
    "slew_A_per_s": "slew",
    "pixel_std_px": "pixel_std",
}
"""The :class:`EpisodeDraws` field each ``plant_set`` key fixes (``latency_s`` in control periods)."""


@functools.cache
def _threads_pay() -> bool:
    """Whether numba has a threading layer that pays here: OpenMP or TBB.  Its fallback, the
    workqueue layer (or ``NUMBA_THREADING_LAYER=workqueue``), ran the step 4x slower than one thread."""
    if str(getattr(numba.config, "THREADING_LAYER", "default")) == "workqueue":
        return False
    for layer in ("numba.np.ufunc.omppool", "numba.np.ufunc.tbbpool"):
        try:
            importlib.import_module(layer)
            return True
        except ImportError:
            continue
    return False


def _step_on_threads(args: tuple[Any, ...]) -> int:
    """:func:`stages.step` on numba's threads (:func:`stages.step_parallel` with
    ``numba.get_num_threads()`` chunks: ``NUMBA_NUM_THREADS`` unless ``numba.set_num_threads`` changed
    it in this thread), leaving torch's thread count as it was: starting numba's OpenMP pool (its
    first ``get_num_threads`` does) sets the process's OpenMP thread count, which is torch's (a
    training script's ``torch.set_num_threads(1)`` read 2 after it)."""
    if not _threads_pay():
        return int(stages.step(*args))
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else 0
    threads = numba.get_num_threads()
    if torch is not None and torch.get_num_threads() != before:
        torch.set_num_threads(before)
    return int(stages.step_parallel(*args, threads) if threads > 1 else stages.step(*args))  # type: ignore[call-arg]


def compile_kernels(system: Any = "5coil", n_envs: int = 1, **kwargs: Any) -> None:
    """Compile (or load from numba's cache) the kernels a simulation with these arguments runs,
    by resetting and stepping a throwaway :class:`EddySimulation` once (zero currents, its own
    generators): the record layouts, and so the kernels' signatures, depend on the arguments, and
    the number of trials picks the driver (threaded from :data:`PARALLEL_MIN_TRIALS` on).  Nothing
    else is touched.

    :param system: the coil system (a name, calibration file or :class:`~eddy_gym.CoilSystem`)
    :param n_envs: the run's number of trials (1 and any number below :data:`PARALLEL_MIN_TRIALS`
        compile the same kernels)
    :param kwargs: the simulation's other arguments (``trajectory``, ``randomize``, ...)
    """
    sim = EddySimulation(system=system, n_envs=n_envs, **kwargs)
    rngs = [np.random.default_rng(k) for k in range(sim.n)]
    sim.reset(np.ones(sim.n, dtype=bool), rngs)
    sim.step(np.zeros((sim.n, sim.system.n_coils)), rngs)


def _rig_plant(plant: Any, n_coils: int) -> RigPlant | None:
    """The rig plant's settings for ``plant=`` (None: the nominal plant).  ``"rig"`` concentrates the
    calibration error near the last coil only on a 5-coil system (the paper's coil 5 under the workspace)."""
    if isinstance(plant, RigPlant):
        return plant
    if plant == "rig":
        return RigPlant() if n_coils >= 5 else FOUR_COIL_RIG
    if plant == "nominal":
        return None
    raise ValueError(f"unknown plant {plant!r}; choose one of {list(PLANTS)} or a RigPlant")


def _float_array(value: Any) -> NDArray[np.float64] | None:
    """``value`` as a float array, or None if it is not numbers."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


def _check_count(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= int(value) <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")


def _check_trajectory(spec: Any) -> None:
    if isinstance(spec, str) and spec not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {spec!r}; choose one of {sorted(TRAJECTORIES)}")
    if not isinstance(spec, (str, Trajectory)):
        raise ValueError(f"trajectory must be a name {sorted(TRAJECTORIES)} or a Trajectory, got {type(spec).__name__}")


def _reward_weights(reward: RewardWeights | dict[str, float] | None) -> RewardWeights:
    """The reward weights from None (defaults), a :class:`RewardWeights` or a dict of its fields."""
    if reward is None:
        return RewardWeights()
    if isinstance(reward, RewardWeights):
        return reward
    if isinstance(reward, dict):
        fields = list(RewardWeights.__dataclass_fields__)
        unknown = sorted(set(reward) - set(fields))
        if unknown:
            raise ValueError(f"unknown reward weights {unknown}; allowed: {fields}")
        return RewardWeights(**{k: float(v) for k, v in reward.items()})
    raise ValueError(f"reward must be a RewardWeights or a dict of its fields, got {type(reward).__name__}")
