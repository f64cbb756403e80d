"""`EddySimulation`: N water-bath trials stepped together; the one code path of both environments.

The single environment is an ``EddySimulation`` with N = 1; the batched vector
environment uses the same class with N >= 1.  One control update:

1. commanded currents = clipped action x current limit; coil targets = coupling @ commanded, saturated;
2. the plant advances one control period (RK4, exact current lag, see :mod:`eddy_gym.dynamics`);
3. the true weight drifts; the cameras capture the new position (noise, dropouts, outliers);
   the detection triangulated ``latency_frames`` updates ago is delivered;
4. reference, lost check, coil-switch flag, reward, observation.

Randomness: each trial has its own ``numpy.random.Generator`` (the env's
``np_random``); a reset draws the episode parameters, a step draws a fixed
block of numbers, so equal seeds give equal trials in either environment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eddy_gym.actuators import ActuatorParams, coil_targets
from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.dynamics import integrate_period
from eddy_gym.envs.step_kernel import n_uniforms, sense_and_score
from eddy_gym.metrics import SWING_FRACTION, SWING_WINDOW
from eddy_gym.observation import MeasurementTracker, ObservationLayout
from eddy_gym.physics import convention_factor, sphere_alpha
from eddy_gym.randomization import DomainRandomization, EpisodeParams, TrialVariation, sample_episode
from eddy_gym.sample import SphereSample
from eddy_gym.sensors import CameraArrays, CameraNoise, PinholeCamera, rig_cameras, simulate_detections, triangulate
from eddy_gym.trajectories import TRAJECTORIES, Trajectory, make_trajectory

__all__ = ["EddySimulation", "RewardWeights", "StepResult", "RANDOM_BLOCK"]

RANDOM_BLOCK = 64
"""Updates' worth of uniforms drawn per Generator call."""


@dataclass(frozen=True)
class RewardWeights:
    """Reward ``r = -tracking * min(|e| / error_scale, error_cap) - power * I.I / (n I_max^2)
    - current_change * |dI|^2 / (n I_max^2)``, and on loss ``-loss_penalty`` minus the capped
    tracking cost of every remaining step of the trajectory (so losing is never cheaper than
    finishing).  ``e`` is the true 3-D tracking error.

    :param tracking: weight of the tracking error (per ``error_scale``)
    :param error_scale: error unit (m), 1 mm
    :param error_cap: largest per-step tracking cost (in error units)
    :param power: weight of the normalised power
    :param current_change: weight of the normalised squared current change per update
    :param loss_penalty: one-off penalty when the sample is lost
    """

    tracking: float = 1.0
    error_scale: float = 1e-3
    error_cap: float = 10.0
    power: float = 0.0
    current_change: float = 0.0
    loss_penalty: float = 100.0

    def __post_init__(self) -> None:
        for name in ("tracking", "error_scale", "error_cap", "power", "current_change", "loss_penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"reward weight {name} must be finite and >= 0, got {value!r}")
        if self.error_scale <= 0:
            raise ValueError(f"error_scale must be > 0 (m), got {self.error_scale!r}")


@dataclass
class StepResult:
    obs: NDArray[np.float32]
    reward: NDArray[np.float64]
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]


class EddySimulation:
    """N independent trials of the sphere in the water bath.

    :param system: coil system (name, path or :class:`CoilSystem`)
    :param n_envs: number of parallel trials
    :param trajectory: ``"cube"``, ``"hold"``, ``"random"`` or a :class:`Trajectory`
    :param trajectory_kwargs: keyword arguments of the trajectory factory
    :param randomize: domain randomization: False, True (defaults) or a :class:`DomainRandomization`
    :param control_hz: control rate (Hz)
    :param substeps: RK4 steps per control period
    :param sample, actuator, camera_noise, trial: nominal settings
    :param cameras: camera models (default: the rig's three)
    :param force_convention: the plant's force law, ``"correct"`` or ``"paper"``
    :param reward: :class:`RewardWeights`
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        n_envs: int = 1,
        trajectory: str | Trajectory = "cube",
        trajectory_kwargs: dict[str, Any] | None = None,
        randomize: bool | DomainRandomization = False,
        control_hz: float = 30.0,
        substeps: int = 2,
        sample: SphereSample | None = None,
        actuator: ActuatorParams | None = None,
        camera_noise: CameraNoise | None = None,
        trial: TrialVariation | None = None,
        cameras: list[PinholeCamera] | None = None,
        force_convention: str = "correct",
        reward: RewardWeights | None = None,
    ) -> None:
        self.system = load_system(system)
        if self.system.workspace is None:
            raise ValueError(f"system {self.system.name!r} has no workspace; add Workspace_Dimensions to its file")
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs!r}")
        if not (math.isfinite(control_hz) and control_hz > 0):
            raise ValueError(f"control_hz must be finite and > 0 (Hz), got {control_hz!r}")
        if int(substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps!r}")
        self.force_factor = convention_factor(force_convention)
        self.force_convention = force_convention
        if isinstance(trajectory, str) and trajectory not in TRAJECTORIES:
            raise ValueError(f"unknown trajectory {trajectory!r}; choose one of {sorted(TRAJECTORIES)}")
        if not isinstance(trajectory, (str, Trajectory)):
            raise ValueError(
                f"trajectory must be a name {sorted(TRAJECTORIES)} or a Trajectory, got {type(trajectory).__name__}"
            )
        if randomize is True:
            randomize = DomainRandomization()
        elif randomize is False or randomize is None:
            randomize = None
        elif not isinstance(randomize, DomainRandomization):
            raise ValueError(f"randomize must be a bool or a DomainRandomization, got {randomize!r}")
        self.domain: DomainRandomization | None = randomize
        self.n = int(n_envs)
        self.dt = 1.0 / control_hz
        self.control_hz = control_hz
        self.substeps = int(substeps)
        self.sample = sample or SphereSample()
        self.actuator = actuator or ActuatorParams()
        self.camera_noise = camera_noise or CameraNoise()
        self.trial = trial or TrialVariation()
        self.reward_weights = reward or RewardWeights()
        self.cameras = cameras if cameras is not None else rig_cameras(self.system.workspace)
        self.cam = CameraArrays.of(self.cameras)
        self.trajectory_spec = trajectory
        self.trajectory_kwargs = dict(trajectory_kwargs or {})
        # a probe trajectory fixes the episode length (random paths all share the duration)
        self._set_trajectory(self._make_trajectory(np.random.default_rng(0)))

        n, nc, ns = self.n, self.system.n_coils, len(self.system.source_positions)
        self.limit = self.system.current_limit
        self.src_coil = self.system.source_coil.astype(np.int64)
        self.box_lo = self.system.workspace[:, 0].copy()
        self.box_hi = self.system.workspace[:, 1].copy()
        self.layout = ObservationLayout(nc, self.system.workspace_center, self.limit)
        lmax = self.camera_noise.latency_frames if self.domain is None else self.domain.latency_frames[1]
        self.n_cam = len(self.cameras)
        self.n_rand = n_uniforms(self.n_cam)
        # state
        self.t = np.zeros(n)
        self.k = np.zeros(n, dtype=np.int64)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.cur = np.zeros((n, nc))
        self.cmd = np.zeros((n, nc))
        self.force = np.zeros((n, 3))
        self.lost = np.zeros(n, dtype=bool)
        # per-episode parameters
        self.weight = np.zeros(n)
        self.weight_nominal = np.zeros(n)
        self.radius = np.full(n, self.sample.radius)
        self.mass = np.ones(n)
        self.drag_scale = np.ones(n)
        self.scale = np.zeros(n)
        self.tau = np.full(n, self.actuator.lag)
        self.slew = np.full(n, self.actuator.slew_rate)
        self.coupling = np.broadcast_to(np.eye(nc), (n, nc, nc)).copy()
        self.src_pos = np.broadcast_to(self.system.source_positions, (n, ns, 3)).copy()
        self.src_mom = np.broadcast_to(self.system.source_moments, (n, ns, 3)).copy()
        self.pixel_std = np.zeros(n)
        self.dropout = np.zeros(n)
        self.outlier = np.zeros(n)
        self.outlier_std = np.zeros(n)
        self.latency = np.zeros(n, dtype=np.int64)
        self.meas_buf = np.full((n, lmax + 1, 3), np.nan)
        self.valid_buf = np.zeros((n, lmax + 1), dtype=bool)
        self.tracker = MeasurementTracker(n)
        self.switch_window = max(1, int(round(SWING_WINDOW / self.dt)))
        self.switch_hist = np.zeros((n, self.switch_window, nc))
        self.switch_count = np.zeros(n, dtype=np.int64)
        self.contact = np.zeros(n, dtype=bool)
        self._reward = np.zeros(n)
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)
        self._switch = np.zeros(n, dtype=bool)
        self.drift_std = np.zeros(n)
        self.episode: list[EpisodeParams | None] = [None] * n
        self._all = np.ones(n, dtype=bool)
        self._rows = np.arange(n)
        self._ublock = np.zeros((n, RANDOM_BLOCK, self.n_rand))
        self._ublock_pos = np.full(n, RANDOM_BLOCK, dtype=np.int64)
        self._identity_coupling = True
        self._drift_decay = math.exp(-self.dt / self.trial.drift_time)

    # ------------------------------------------------------------------ trajectories
    @property
    def _is_random(self) -> bool:
        return self.trajectory_spec == "random"

    def _make_trajectory(self, rng: np.random.Generator, spec: str | Trajectory | None = None) -> Trajectory:
        spec = self.trajectory_spec if spec is None else spec
        if isinstance(spec, Trajectory):
            return spec
        return make_trajectory(spec, self.system.workspace, rng=rng, **self.trajectory_kwargs)

    def _table(self, traj: Trajectory) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        times = np.arange(self.max_steps + 1) * self.dt
        return traj.sample(times)

    def trajectory(self, i: int = 0) -> Trajectory:
        """The trajectory trial ``i`` follows."""
        return self._trajectories[i]

    def reference(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Reference position and velocity (N, 3) at each trial's current update."""
        k = np.minimum(self.k, self.max_steps)
        if self._shared_table is not None:
            return self._shared_table[0][k], self._shared_table[1][k]
        rows = np.arange(self.n)
        return self._ref_pos[rows, k], self._ref_vel[rows, k]

    def _set_trajectory(self, probe: Trajectory) -> None:
        """Fix the episode length and reference tables from a (probe) trajectory."""
        self.max_steps = int(round(probe.duration * self.control_hz))
        self._trajectories = [probe] * self.n
        if self._is_random:
            self._shared_table = None
            self._ref_pos = np.zeros((self.n, self.max_steps + 1, 3))
            self._ref_vel = np.zeros((self.n, self.max_steps + 1, 3))
        else:
            self._shared_table = self._table(probe)

    # ------------------------------------------------------------------ reset
    def reset(
        self, mask: NDArray[np.bool_], rngs: list[np.random.Generator], options: dict[str, Any] | None = None
    ) -> StepResult:
        """Start new episodes for the trials in ``mask``; returns the full batch's observation."""
        options = dict(options or {})
        unknown = sorted(set(options) - {"start", "trajectory", "currents", "weight"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: ['currents', 'start', 'trajectory', 'weight']")
        if "trajectory" in options:
            spec = options["trajectory"]
            if isinstance(spec, str) and spec not in TRAJECTORIES:
                raise ValueError(f"unknown trajectory {spec!r}; choose one of {sorted(TRAJECTORIES)}")
            if not np.all(mask):
                raise ValueError("reset(options={'trajectory': ...}) must reset every trial at once")
            self.trajectory_spec = spec
            self._set_trajectory(self._make_trajectory(rngs[0]))
        for i in np.nonzero(mask)[0]:
            self._reset_one(int(i), rngs[i], options)
        self._identity_coupling = bool(np.all(self.coupling == np.eye(self.system.n_coils)))
        pos_ref, vel_ref = self.reference()
        obs = self._observe(pos_ref, vel_ref)
        self.ref_pos, self.ref_vel = pos_ref, vel_ref
        self._switch[mask] = False
        return StepResult(obs, np.zeros(self.n), np.zeros(self.n, bool), np.zeros(self.n, bool))

    def _reset_one(self, i: int, rng: np.random.Generator, options: dict[str, Any]) -> None:
        if self._is_random:
            traj = self._make_trajectory(rng)
            self._trajectories[i] = traj
            self._ref_pos[i], self._ref_vel[i] = self._table(traj)
        traj = self._trajectories[i]
        ep = sample_episode(
            rng, self.system, self.sample, self.actuator, self.camera_noise, self.trial, traj.start, self.domain
        )
        if "start" in options:
            start = np.asarray(options["start"], dtype=float)
            if start.shape != (3,) or not np.all(np.isfinite(start)):
                raise ValueError(f"reset option 'start' must be a finite 3-vector (m), got {options['start']!r}")
            ep.start = start
        margin = ep.radius
        if np.any(ep.start - margin <= self.box_lo) or np.any(ep.start + margin >= self.box_hi):
            raise ValueError(
                f"start {np.round(ep.start * 1e3, 2).tolist()} mm leaves less than one radius to a workspace face"
            )
        if "weight" in options:
            ep.weight = ep.weight_nominal = float(options["weight"])
        currents = np.zeros(self.system.n_coils)
        if "currents" in options:
            currents = np.asarray(options["currents"], dtype=float)
            if (
                currents.shape != (self.system.n_coils,)
                or not np.all(np.isfinite(currents))
                or np.any(np.abs(currents) > self.limit)
            ):
                raise ValueError(
                    f"reset option 'currents' must be {self.system.n_coils} finite values within +-{self.limit} A, got {options['currents']!r}"
                )
        self.episode[i] = ep
        self.t[i] = 0.0
        self.k[i] = 0
        self.pos[i] = ep.start
        self.vel[i] = 0.0
        self.cur[i] = currents
        self.cmd[i] = currents
        self.lost[i] = False
        drift = self.trial.weight_drift * ep.weight_nominal
        self.weight_nominal[i] = ep.weight_nominal
        self.weight[i] = ep.weight + drift * rng.standard_normal()
        self.drift_std[i] = drift * math.sqrt(1.0 - math.exp(-2.0 * self.dt / self.trial.drift_time))
        self.radius[i] = ep.radius
        self.mass[i] = ep.mass
        self.drag_scale[i] = ep.drag_scale
        alpha = float(sphere_alpha(ep.radius, self.sample.conductivity, self.system.frequency))
        self.scale[i] = alpha * self.force_factor * ep.force_scale
        self.tau[i] = ep.lag
        self.slew[i] = ep.slew_rate
        self.coupling[i] = ep.coupling
        self.src_pos[i] = ep.source_positions
        self.src_mom[i] = ep.source_moments
        cam = ep.camera
        self.pixel_std[i], self.dropout[i], self.outlier[i], self.outlier_std[i] = (
            cam.pixel_std,
            cam.dropout,
            cam.outlier,
            cam.outlier_std,
        )
        self.latency[i] = cam.latency_frames
        # the sample rests at its start: every buffered frame sees it there
        meas, valid = self._capture(i, rng.random(self.n_rand))
        self.meas_buf[i] = meas
        self.valid_buf[i] = valid
        one = np.zeros(self.n, dtype=bool)
        one[i] = True
        self.tracker.reset(one, meas if valid else ep.start, valid)
        self.switch_hist[i] = 0.0
        self.switch_count[i] = 0
        self._ublock_pos[i] = RANDOM_BLOCK  # a new episode starts a new block
        self.force[i] = 0.0

    # ------------------------------------------------------------------ step
    def _capture(self, i: int, u: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool]:
        """One camera frame of trial ``i`` with numpy (at reset; steps use the compiled kernel)."""
        c = self.n_cam
        per_cam = u[: 4 * c].reshape(c, 4)
        radius = np.sqrt(-2.0 * np.log(np.maximum(per_cam[:, 2], 1e-300)))
        angle = 2 * np.pi * per_cam[:, 3]
        normals = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
        one = slice(i, i + 1)
        px, seen = simulate_detections(
            self.cam.projections, self.cam.sizes, self.pos[one],
            self.pixel_std[one], self.dropout[one], self.outlier[one], self.outlier_std[one],
            per_cam[None, :, :2], normals[None],
        )  # fmt: skip
        pts, ok = triangulate(self.cam.projections, px, seen)
        return pts[0], bool(ok[0])

    def _uniforms(self, active: NDArray[np.bool_], rngs: list[np.random.Generator]) -> NDArray[np.float64]:
        """This update's uniforms (N, R), drawn from each trial's Generator in blocks of
        ``RANDOM_BLOCK`` updates (one Generator call per block, not per update)."""
        pos = self._ublock_pos
        if active is self._all:
            if pos.max() >= RANDOM_BLOCK:
                for i in np.nonzero(pos >= RANDOM_BLOCK)[0]:
                    self._ublock[i] = rngs[i].random((RANDOM_BLOCK, self.n_rand))
                    pos[i] = 0
            u = self._ublock[self._rows, pos]
            pos += 1
            return u
        for i in np.nonzero(active & (pos >= RANDOM_BLOCK))[0]:
            self._ublock[i] = rngs[i].random((RANDOM_BLOCK, self.n_rand))
            pos[i] = 0
        u = self._ublock[self._rows, np.minimum(pos, RANDOM_BLOCK - 1)]
        pos[active] += 1
        return u

    def step(
        self, actions: NDArray[np.floating], rngs: list[np.random.Generator], active: NDArray[np.bool_] | None = None
    ) -> StepResult:
        """Advance every trial (or those in ``active``) one control update.

        :param actions: (N, n) in [-1, 1] (clipped), scaled by the current limit
        :param rngs: one Generator per trial
        :param active: trials to advance (the others keep their state and draw nothing)
        """
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.n, self.system.n_coils):
            raise ValueError(f"actions must have shape ({self.n}, {self.system.n_coils}), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[:3].tolist()
            raise ValueError(
                f"actions must be finite; got {a[~np.isfinite(a)][:3].tolist()} at indices {bad}; allowed: [-1, 1] (clipped)"
            )
        if active is None:
            active = self._all
            cmd = np.maximum(np.minimum(a, 1.0), -1.0) * self.limit
        else:
            active = np.asarray(active, dtype=bool)
            cmd = np.where(active[:, None], np.clip(a, -1.0, 1.0) * self.limit, self.cmd)
        u = self._uniforms(active, rngs)
        target = cmd if self._identity_coupling else coil_targets(cmd, self.coupling, self.limit)
        integrate_period(
            active, self.pos, self.vel, self.cur, target, self.tau, self.slew, self.dt, self.substeps,
            self.src_pos, self.src_mom, self.src_coil, self.scale, self.weight, self.mass,
            self.radius, self.sample.viscosity, self.sample.fluid_density, self.drag_scale,
            self.box_lo, self.box_hi, self.force, self.contact,
        )  # fmt: skip
        if active is self._all:
            self.t += self.dt
            self.k += 1
        else:
            self.t[active] += self.dt
            self.k[active] += 1
        pos_ref, vel_ref = self.reference()
        w, tr = self.reward_weights, self.tracker
        sense_and_score(
            active, self.pos, self.t, self.k, self.max_steps, u,
            self.weight, self.weight_nominal, self._drift_decay, self.drift_std,
            self.cam.projections, self.cam.sizes, self.pixel_std, self.dropout, self.outlier, self.outlier_std,
            self.latency, self.meas_buf, self.valid_buf,
            tr.last, tr.last_t, tr.vel, tr.age, tr.fresh,
            self.switch_hist, self.switch_count, cmd, self.cmd, SWING_FRACTION * self.limit,
            self.radius, self.box_lo, self.box_hi, self.contact, self.lost, pos_ref,
            w.tracking, w.error_scale, w.error_cap, w.power, w.current_change, w.loss_penalty,
            self.system.n_coils * self.limit**2,
            self._reward, self._terminated, self._truncated, self._switch,
        )  # fmt: skip
        self.cmd = cmd
        obs = self._observe(pos_ref, vel_ref)
        self.ref_pos, self.ref_vel = pos_ref, vel_ref
        return StepResult(obs, self._reward.copy(), self._terminated.copy(), self._truncated.copy())

    def _observe(self, pos_ref: NDArray[np.float64], vel_ref: NDArray[np.float64]) -> NDArray[np.float32]:
        tr = self.tracker
        return self.layout.build(tr.last, tr.vel, pos_ref, vel_ref, self.cmd, tr.age, tr.fresh, self.t)

    def batch_info(self) -> dict[str, NDArray[Any]]:
        """The ``info`` of every trial as arrays (leading dimension N); true state in SI."""
        return {
            "time": self.t.copy(),
            "position": self.pos.copy(),
            "velocity": self.vel.copy(),
            "reference": self.ref_pos.copy(),
            "reference_velocity": self.ref_vel.copy(),
            "currents": self.cur.copy(),
            "currents_commanded": self.cmd.copy(),
            "force": self.force.copy(),
            "power": np.einsum("ij,ij->i", self.cmd, self.cmd),
            "coil_switch": self._switch.copy(),
            "lost": self.lost.copy(),
            "weight": self.weight.copy(),
            "measurement": self.tracker.last.copy(),
        }

    def trial_info(self, i: int) -> dict[str, Any]:
        """The ``info`` of trial ``i``: true position (m), velocity (m/s), actual and commanded
        currents (A), reference (m, m/s), magnetic force (N), power I.I (A^2), coil-switch flag,
        lost flag, true weight (N) and the last valid measurement (m)."""
        cmd = self.cmd[i]
        return {
            "time": float(self.t[i]),
            "position": self.pos[i].copy(),
            "velocity": self.vel[i].copy(),
            "reference": self.ref_pos[i].copy(),
            "reference_velocity": self.ref_vel[i].copy(),
            "currents": self.cur[i].copy(),
            "currents_commanded": cmd.copy(),
            "force": self.force[i].copy(),
            "power": float(cmd @ cmd),
            "coil_switch": bool(self._switch[i]),
            "lost": bool(self.lost[i]),
            "weight": float(self.weight[i]),
            "measurement": self.tracker.last[i].copy(),
        }
