"""Variation between episodes, all seeded.

Two kinds:

* **Trial variation** (:class:`TrialVariation`, always on, as in the lab): the
  true effective weight is drawn within +-10% of nominal per episode and drifts
  slowly (an Ornstein-Uhlenbeck process, as with water temperature); the start
  position is within a few mm of the trajectory start; sensor noise.  Controllers
  do not know any of it.
* **Domain randomization** (:class:`DomainRandomization`, ``randomize=True`` or
  a named level, for training and stress tests): ranges of sphere radius and
  weight, drag, force scale (0.5-2, log-uniform: covers the paper's 2x
  convention seen from either side), calibration error (perturbed dipole
  positions, strengths and directions), current lag, cross-coupling, camera
  noise, dropouts, outliers and latency.  Levels: ``"default"`` (narrow: the
  shipped baseline loses about 1 trial in 10) and ``"wide"`` (it loses 1-4 in 10,
  open loop most; docs/results.md).

A reset draws one fixed-size block of uniforms per episode from that trial's
Generator (:func:`reset_draws` numbers), and :func:`sample_episodes` turns the
blocks of every trial being reset into their parameters in one vectorised
pass, so resetting many trials costs about as much as resetting one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

from eddy_gym.calibration import CoilSystem
from eddy_gym.plant.actuators import ActuatorParams, cross_coupling
from eddy_gym.plant.sample import SphereSample, inertial_mass
from eddy_gym.renamed import renamed_fields
from eddy_gym.sensing.cameras import MAX_LATENCY_FRAMES, CameraNoise

__all__ = [
    "TrialVariation",
    "DomainRandomization",
    "RANDOMIZATION_LEVELS",
    "domain_randomization",
    "EpisodeDraws",
    "reset_draws",
    "sample_episodes",
    "standard_normals",
    "uniform_between",
]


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
    :param last_coil_error: the last coil's calibration errors as a multiple of the others' (1: the same)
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
    last_coil_error: float = 1.0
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
        lo, hi = self.latency_frames
        if not 0 <= lo <= hi <= MAX_LATENCY_FRAMES:
            raise ValueError(
                f"latency_frames must be (low, high) with 0 <= low <= high <= {MAX_LATENCY_FRAMES}, got {self.latency_frames!r}"
            )
        for name in (
            "calibration_position",
            "calibration_strength",
            "calibration_direction",
            "coupling",
            "last_coil_error",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")

    @classmethod
    def wide(cls) -> DomainRandomization:
        """The ``"wide"`` level: radius 8-12 mm, weight 30-90 uN, calibration error 1.5 mm / 5% / 2 deg,
        coupling 2% (6% for pairs with the last coil), force scale 0.5-2, lag 50-200 ms, latency
        1-3 frames: ranges under which the fixed baseline controller loses trials."""
        return cls(
            radius=(0.008, 0.012),
            weight=(30e-6, 90e-6),
            calibration_position=1.5e-3,
            calibration_strength=0.05,
            calibration_direction=math.radians(2.0),
            coupling=0.02,
            force_scale=(0.5, 2.0),
            lag=(0.05, 0.2),
            latency_frames=(1, 3),
        )


RANDOMIZATION_LEVELS = ("default", "wide")
"""Named domain-randomization levels."""


def domain_randomization(level: bool | str | DomainRandomization | None) -> DomainRandomization | None:
    """The ranges for ``randomize=``: False/None (off), True or ``"default"``, ``"wide"``, or given ranges."""
    if level is None or level is False:
        return None
    if level is True or level == "default":
        return DomainRandomization()
    if level == "wide":
        return DomainRandomization.wide()
    if isinstance(level, DomainRandomization):
        return level
    raise ValueError(
        f"randomize must be a bool, one of {list(RANDOMIZATION_LEVELS)} or a DomainRandomization, got {level!r}"
    )


@renamed_fields(slew_rate="slew")
@dataclass
class EpisodeDraws:
    """The true parameters of M episodes (leading dimension M, SI)."""

    weight_nominal: NDArray[np.float64]
    """True effective weight the slow drift is centred on (N)."""
    drift_normal: NDArray[np.float64]
    """Standard normal draw of the drift's starting value (the weight starts at nominal + drift std x it)."""
    radius: NDArray[np.float64]
    mass: NDArray[np.float64]
    drag_scale: NDArray[np.float64]
    force_scale: NDArray[np.float64]
    lag: NDArray[np.float64]
    slew: NDArray[np.float64]
    coupling: NDArray[np.float64]
    source_positions: NDArray[np.float64]
    source_moments: NDArray[np.float64]
    pixel_std: NDArray[np.float64]
    dropout: NDArray[np.float64]
    outlier: NDArray[np.float64]
    outlier_std: NDArray[np.float64]
    latency_frames: NDArray[np.int64]
    start_offset: NDArray[np.float64]
    """Start position minus the trajectory start (m)."""


def reset_draws(n_coils: int, n_sources: int) -> int:
    """Uniforms drawn per episode at reset (the same count with or without randomization)."""
    return _Columns(n_coils, n_sources).total


class _Columns:
    """Where each quantity sits in a reset block of uniforms."""

    def __init__(self, n_coils: int, n_sources: int) -> None:
        sizes = {
            "radius": 1,
            "weight": 1,
            "drag": 1,
            "force": 1,
            "lag": 1,
            "src_pos": 3 * n_sources,
            "src_tilt": 3 * n_sources,
            "src_strength": n_sources,
            "coupling": n_coils * n_coils,
            "camera": 4,
            "spread": 1,
            "direction": 3,
            "distance": 1,
            "drift": 1,
        }
        self.slices: dict[str, slice] = {}
        k = 0
        for name, size in sizes.items():
            self.slices[name] = slice(k, k + size)
            k += size
        self.total = k


def standard_normals(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Standard normals from uniforms in [0, 1) (inverse CDF)."""
    return ndtri(np.clip(u, 1e-300, 1.0 - 1e-16))


def uniform_between(u: NDArray[np.float64], lo_hi: tuple[float, float]) -> NDArray[np.float64]:
    """Uniforms in [0, 1) mapped onto [low, high)."""
    lo, hi = lo_hi
    return lo + (hi - lo) * u


def _perturbed_sources(
    system: CoilSystem, dr: DomainRandomization, pos_n: NDArray, tilt_n: NDArray, strength_n: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True dipoles (M, S, 3) from the nominal ones and standard normals (M, S, 3), (M, S, 3), (M, S)."""
    factor = np.where(system.source_coil == system.n_coils - 1, dr.last_coil_error, 1.0)  # (S,)
    pos = system.source_positions + dr.calibration_position * factor[:, None] * pos_n
    mom = system.source_moments
    strength = np.linalg.norm(mom, axis=1, keepdims=True)
    direction = mom / np.where(strength > 0, strength, 1.0)
    tilt = dr.calibration_direction * factor[:, None] * tilt_n
    tilt -= np.sum(tilt * direction, axis=-1, keepdims=True) * direction  # perpendicular: a small rotation
    direction = direction + tilt
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    strength = strength * (1.0 + dr.calibration_strength * factor[:, None] * strength_n[..., None])
    return pos, direction * strength


def sample_episodes(
    u: NDArray[np.float64],
    system: CoilSystem,
    sample: SphereSample,
    actuator: ActuatorParams,
    camera: CameraNoise,
    trial: TrialVariation,
    domain: DomainRandomization | None = None,
) -> EpisodeDraws:
    """The true parameters of M episodes from their reset blocks ``u`` (M, :func:`reset_draws`).

    Without ``domain`` the randomization columns are drawn but unused, so a
    trial's stream does not depend on whether randomization is on.
    """
    m = u.shape[0]
    n, s = system.n_coils, len(system.source_positions)
    col = _Columns(n, s).slices
    ones = np.ones(m)
    base = system.coupling if actuator.coupling is None else np.asarray(actuator.coupling, dtype=float)
    assert base is not None  # CoilSystem fills in the identity
    coupling = np.broadcast_to(base, (m, n, n)).copy()
    if domain is None:
        radius, weight, drag = sample.radius * ones, sample.weight * ones, ones.copy()
        force, lag = ones.copy(), actuator.lag * ones
        src_pos = np.broadcast_to(system.source_positions, (m, s, 3)).copy()
        src_mom = np.broadcast_to(system.source_moments, (m, s, 3)).copy()
        pixel = camera.pixel_std * ones
        dropout, outlier = camera.dropout * ones, camera.outlier * ones
        latency_frames = np.full(m, int(camera.latency_frames), dtype=np.int64)
    else:
        radius = uniform_between(u[:, col["radius"]][:, 0], domain.radius)
        weight = uniform_between(u[:, col["weight"]][:, 0], domain.weight)
        drag = uniform_between(u[:, col["drag"]][:, 0], domain.drag_scale)
        log_f = uniform_between(
            u[:, col["force"]][:, 0], (math.log(domain.force_scale[0]), math.log(domain.force_scale[1]))
        )
        force = np.exp(log_f)
        lag = uniform_between(u[:, col["lag"]][:, 0], domain.lag)
        src_pos, src_mom = _perturbed_sources(
            system,
            domain,
            standard_normals(u[:, col["src_pos"]]).reshape(m, s, 3),
            standard_normals(u[:, col["src_tilt"]]).reshape(m, s, 3),
            standard_normals(u[:, col["src_strength"]]),
        )
        pattern = cross_coupling(n, strength=1.0) - np.eye(n)  # the coupling rule: 3x for the last coil
        coupling = coupling + domain.coupling * pattern * standard_normals(u[:, col["coupling"]]).reshape(m, n, n)
        cam = u[:, col["camera"]]
        pixel = uniform_between(cam[:, 0], domain.pixel_std)
        dropout = uniform_between(cam[:, 1], domain.dropout)
        outlier = uniform_between(cam[:, 2], domain.outlier)
        lo, hi = domain.latency_frames
        latency_frames = np.minimum(lo + np.floor(cam[:, 3] * (hi - lo + 1)), hi).astype(np.int64)
    nominal_weight = weight * (1.0 + trial.weight_spread * (2.0 * u[:, col["spread"]][:, 0] - 1.0))
    direction = standard_normals(u[:, col["direction"]])
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    offset = direction * (trial.start_radius * u[:, col["distance"]] ** (1.0 / 3.0))
    return EpisodeDraws(
        weight_nominal=nominal_weight,
        drift_normal=standard_normals(u[:, col["drift"]][:, 0]),
        radius=radius,
        mass=inertial_mass(radius, sample.fluid_density),
        drag_scale=drag,
        force_scale=force,
        lag=lag,
        slew=actuator.slew * ones,
        coupling=coupling,
        source_positions=src_pos,
        source_moments=src_mom,
        pixel_std=pixel,
        dropout=dropout,
        outlier=outlier,
        outlier_std=camera.outlier_std * ones,
        latency_frames=latency_frames,
        start_offset=offset,
    )
