"""Variation between episodes, all seeded (DESIGN.md section 5).

Two kinds:

* **Trial variation** (:class:`TrialVariation`, always on, as in the lab): the
  true effective weight is drawn within +-10% of nominal per episode and drifts
  slowly (an Ornstein-Uhlenbeck process, as with water temperature); the start
  position is within a few mm of the trajectory start; sensor noise.  Controllers
  do not know any of it.
* **Domain randomization** (:class:`DomainRandomization`, ``randomize=True``,
  for training): broad ranges of sphere radius and weight, drag, force scale
  (0.5-2, log-uniform: covers the paper's 2x convention seen from either side),
  calibration error (perturbed dipole positions, strengths and directions),
  current lag, cross-coupling, camera noise, dropouts, outliers and latency.

:func:`sample_episode` draws one episode's :class:`EpisodeParams` from a
Generator; the environment keeps one Generator per sub-environment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from eddy_gym.actuators import ActuatorParams
from eddy_gym.calibration import CoilSystem
from eddy_gym.sample import SphereSample
from eddy_gym.sensors import CameraNoise

__all__ = ["TrialVariation", "DomainRandomization", "EpisodeParams", "sample_episode"]


def _check_range(name: str, lo_hi: tuple[float, float], positive: bool = True) -> None:
    lo, hi = lo_hi
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi) or (positive and lo <= 0):
        raise ValueError(
            f"{name} must be a finite (low, high) range with low <= high{' and low > 0' if positive else ''}, got {lo_hi!r}"
        )


@dataclass(frozen=True)
class TrialVariation:
    """Always-on, lab-like variation between and within trials.

    :param weight_spread: true weight uniform in nominal * (1 +- spread)
    :param weight_drift: stationary std of the slow weight drift (fraction of nominal)
    :param drift_time: correlation time of the drift (s)
    :param start_radius: start position uniform in a ball of this radius around the trajectory start (m)
    """

    weight_spread: float = 0.10
    weight_drift: float = 0.02
    drift_time: float = 60.0
    start_radius: float = 0.003

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TrialVariation.{f.name} must be finite and >= 0, got {value!r}")
        if self.drift_time <= 0:
            raise ValueError(f"TrialVariation.drift_time must be > 0 s, got {self.drift_time!r}")


@dataclass(frozen=True)
class DomainRandomization:
    """Ranges for domain randomization (each episode draws one value per field).

    :param radius: sphere radius range (m)
    :param weight: nominal effective weight range (N); trial variation applies on top
    :param drag_scale: multiplier of the drag law
    :param force_scale: multiplier of the magnetic force, log-uniform (0.5 and 2 are the
        paper's force convention seen from the correct one and vice versa)
    :param calibration_position: std of each true dipole position error (m)
    :param calibration_strength: relative std of each true dipole strength
    :param calibration_direction: std of each true dipole direction error (rad)
    :param lag: coil current time constant range (s)
    :param coupling: std of the off-diagonal cross-coupling (3x for pairs with the last coil)
    :param pixel_std: camera pixel noise range (px)
    :param dropout: per-frame dropout probability range
    :param outlier: per-frame outlier probability range
    :param latency_frames: camera latency range (frames, inclusive)
    """

    radius: tuple[float, float] = (0.0095, 0.0105)
    weight: tuple[float, float] = (40e-6, 75e-6)
    drag_scale: tuple[float, float] = (0.7, 1.5)
    force_scale: tuple[float, float] = (0.5, 2.0)
    calibration_position: float = 0.5e-3
    calibration_strength: float = 0.02
    calibration_direction: float = math.radians(1.0)
    lag: tuple[float, float] = (0.05, 0.2)
    coupling: float = 0.01
    pixel_std: tuple[float, float] = (0.2, 2.0)
    dropout: tuple[float, float] = (0.0, 0.05)
    outlier: tuple[float, float] = (0.0, 0.02)
    latency_frames: tuple[int, int] = (1, 2)

    def __post_init__(self) -> None:
        for name in ("radius", "weight", "drag_scale", "force_scale", "lag"):
            _check_range(name, getattr(self, name))
        for name in ("pixel_std", "dropout", "outlier"):
            _check_range(name, getattr(self, name), positive=False)
        if self.latency_frames[0] < 0 or self.latency_frames[0] > self.latency_frames[1]:
            raise ValueError(f"latency_frames must be (low, high) with 0 <= low <= high, got {self.latency_frames!r}")


@dataclass
class EpisodeParams:
    """Everything the plant and cameras need for one episode (true values, SI)."""

    weight: float
    """True effective weight at the start (N)."""
    weight_nominal: float
    """Weight the drift is centred on (N)."""
    radius: float
    mass: float
    drag_scale: float
    force_scale: float
    lag: float
    slew_rate: float
    coupling: NDArray[np.float64]
    source_positions: NDArray[np.float64]
    source_moments: NDArray[np.float64]
    camera: CameraNoise
    start: NDArray[np.float64]


def _perturbed_sources(
    system: CoilSystem, rng: np.random.Generator, dr: DomainRandomization
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    pos = system.source_positions + rng.normal(scale=dr.calibration_position, size=(len(system.source_positions), 3))
    mom = system.source_moments
    strength = np.linalg.norm(mom, axis=1, keepdims=True)
    direction = mom / np.where(strength > 0, strength, 1.0)
    tilt = rng.normal(scale=dr.calibration_direction, size=direction.shape)
    tilt -= np.sum(tilt * direction, axis=1, keepdims=True) * direction  # perpendicular: a small rotation
    direction = direction + tilt
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    strength = strength * (1.0 + rng.normal(scale=dr.calibration_strength, size=strength.shape))
    return pos, direction * strength


def sample_episode(
    rng: np.random.Generator,
    system: CoilSystem,
    sample: SphereSample,
    actuator: ActuatorParams,
    camera: CameraNoise,
    trial: TrialVariation,
    start: NDArray[np.float64],
    domain: DomainRandomization | None = None,
) -> EpisodeParams:
    """Draw one episode's true parameters.

    The draws happen in a fixed order so that equal seeds give equal episodes in
    the single and the batched environment.
    """
    coupling = system.coupling if actuator.coupling is None else np.asarray(actuator.coupling, dtype=float)
    radius, weight, drag, force, lag = sample.radius, sample.weight, 1.0, 1.0, actuator.lag
    src_pos, src_mom = system.source_positions, system.source_moments
    cam = camera
    if domain is not None:
        radius = rng.uniform(*domain.radius)
        weight = rng.uniform(*domain.weight)
        drag = rng.uniform(*domain.drag_scale)
        force = math.exp(rng.uniform(math.log(domain.force_scale[0]), math.log(domain.force_scale[1])))
        lag = rng.uniform(*domain.lag)
        src_pos, src_mom = _perturbed_sources(system, rng, domain)
        n = system.n_coils
        off = rng.normal(scale=domain.coupling, size=(n, n))
        off[-1, :] *= 3.0
        off[:, -1] *= 3.0
        np.fill_diagonal(off, 0.0)
        coupling = coupling + off
        cam = CameraNoise(
            pixel_std=rng.uniform(*domain.pixel_std),
            dropout=rng.uniform(*domain.dropout),
            outlier=rng.uniform(*domain.outlier),
            outlier_std=camera.outlier_std,
            latency_frames=int(rng.integers(domain.latency_frames[0], domain.latency_frames[1] + 1)),
        )
    nominal_weight = weight * (1.0 + rng.uniform(-trial.weight_spread, trial.weight_spread))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    offset = direction * trial.start_radius * rng.uniform() ** (1.0 / 3.0)
    scaled = SphereSample(radius, sample.conductivity, nominal_weight, sample.fluid_density, sample.viscosity)
    return EpisodeParams(
        weight=nominal_weight,
        weight_nominal=nominal_weight,
        radius=radius,
        mass=scaled.mass,
        drag_scale=drag,
        force_scale=force,
        lag=lag,
        slew_rate=actuator.slew_rate,
        coupling=coupling,
        source_positions=src_pos,
        source_moments=src_mom,
        camera=cam,
        start=np.asarray(start, dtype=float) + offset,
    )
