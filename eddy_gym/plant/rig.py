"""The rig-realistic plant (``plant="rig"``): the error sources of the paper's rig, each a seeded parameter.

The nominal plant is kinder than the real rig: its coils are exactly the
calibration's dipoles, its cameras see Gaussian pixel noise, its water is
still.  :class:`RigPlant` adds what the paper ("Non-Contact Manipulation of
Induced Magnetic Dipoles", arXiv 2511.02761) reports or implies, and labels
what it does not state as an assumption.  Every value is documented in
docs/plant.md with its evidence.

Per episode (drawn at reset from the trial's Generator) and per update (from
the same stream as the rest of the step):

* **calibration error**: each true dipole's position, strength and direction
  perturbed around the nominal calibration, and a *near-field source* of the
  last coil: a small dipole of random direction between that coil and the
  workspace face nearest it, standing in for what a point-dipole model of a
  large coil misses close to it.  Its field falls off steeply, so the error
  is concentrated near the last coil (the paper: R^2 = 0.988 "with most of
  the error found close to the fifth coil"); :func:`calibration_r2` measures
  the fit quality a draw corresponds to and :func:`near_field_position`
  places the source;
* **cross-coupling** between coil drivers (1%), 3x for pairs with the last coil;
* **force scale** 1 +- 5% (sphere conductivity, amplitude calibration);
* **weight** nominal +- 20% per trial, the slow drift of the trial variation,
  and a linear ramp (water warming: about 5.7 uN/K for this sample);
* **cameras**: white pixel noise, a slowly correlated bias per camera and axis
  (an Ornstein-Uhlenbeck process: lighting, refraction through the bath wall),
  and outliers in bursts of 3-15 frames, each burst a displaced blob held for
  its length (a bubble, a reflection); latency of 2-3 frames;
* **coils**: lag 100-200 ms and slew 500-1000 A/s per trial;
* **drag** x1.3-2 (walls of the bath, the sample's surface);
* **background flow** of the bath, an Ornstein-Uhlenbeck velocity of
  ~0.5 mm/s per axis with a 20 s correlation time, which the drag acts on.

The per-update draws come after the nominal plant's (:func:`n_step_uniforms`),
and the reset draws after its reset block (:func:`n_reset_uniforms`), so the
nominal plant's random streams are the same with or without this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from eddy_gym.kernels.fastfield import actuation_at
from eddy_gym.plant.randomization import DomainRandomization, standard_normals, uniform_between

__all__ = [
    "RigPlant",
    "PLANTS",
    "RigDraws",
    "n_step_uniforms",
    "n_reset_uniforms",
    "sample_rig",
    "calibration_r2",
    "near_field_position",
    "last_coil_strength",
    "FOUR_COIL_RIG",
]

PLANTS = ("nominal", "rig")
"""The plants ``plant=`` selects."""


def _check_pair(name: str, lo_hi: tuple[float, float]) -> None:
    lo, hi = lo_hi
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
        raise ValueError(f"RigPlant.{name} must be a finite (low, high) range with 0 <= low <= high, got {lo_hi!r}")


@dataclass(frozen=True)
class RigPlant:
    """The rig's error sources (SI; ranges are uniform per trial unless said).

    :param calibration_position: std of each true dipole's position error (m), coils but the last
    :param calibration_strength: relative std of each true dipole's strength, coils but the last
    :param calibration_direction: std of each true dipole's direction error (rad), coils but the last
    :param last_coil_error: the last coil's dipole errors as a multiple of the others'
    :param near_field_strength: std of each component of the last coil's near-field source moment,
        as a fraction of that coil's calibrated moment (0: no near-field error)
    :param near_field_depth: distance of the near-field source outside the workspace face nearest
        the last coil (m), on the line from that coil's dipoles to the face
    :param coupling: std of the off-diagonal driver cross-coupling (3x for pairs with the last coil)
    :param force_scale: force multiplier range (1 +- 5%)
    :param weight_spread: true weight uniform in nominal * (1 +- spread) per trial
    :param weight_drift: stationary std of the slow weight drift (fraction of nominal)
    :param weight_ramp: largest |linear weight ramp| (N/s), uniform in +-
    :param pixel_std: white pixel noise (px)
    :param bias_std: stationary std range of the correlated pixel bias (px, per camera and axis)
    :param bias_time: correlation time of the pixel bias (s)
    :param outlier_fraction: fraction of frames that are outliers, range (per camera)
    :param burst_frames: outlier burst length range (frames, inclusive)
    :param outlier_std: std of a burst's pixel displacement (px)
    :param dropout: per-frame dropout probability
    :param latency_frames: camera latency range (frames, inclusive)
    :param lag: coil current time constant range (s)
    :param slew: coil slew-rate range (A/s)
    :param drag_scale: drag multiplier range
    :param flow_std: stationary std of the background flow per axis (m/s)
    :param flow_time: correlation time of the background flow (s)
    """

    calibration_position: float = 0.5e-3
    calibration_strength: float = 0.02
    calibration_direction: float = math.radians(0.75)
    last_coil_error: float = 1.0
    near_field_strength: float = 0.0075
    near_field_depth: float = 8e-3
    coupling: float = 0.01
    force_scale: tuple[float, float] = (0.95, 1.05)
    weight_spread: float = 0.20
    weight_drift: float = 0.02
    weight_ramp: float = 0.01e-6
    pixel_std: float = 0.5
    bias_std: tuple[float, float] = (0.5, 1.0)
    bias_time: float = 10.0
    outlier_fraction: tuple[float, float] = (0.01, 0.02)
    burst_frames: tuple[int, int] = (3, 15)
    outlier_std: float = 4.0
    dropout: float = 0.01
    latency_frames: tuple[int, int] = (2, 3)
    lag: tuple[float, float] = (0.10, 0.20)
    slew: tuple[float, float] = (500.0, 1000.0)
    drag_scale: tuple[float, float] = (1.3, 2.0)
    flow_std: float = 0.5e-3
    flow_time: float = 20.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                _check_pair(f.name, value)
            elif not (math.isfinite(value) and value >= 0):
                raise ValueError(f"RigPlant.{f.name} must be finite and >= 0, got {value!r}")
        for name in ("bias_time", "flow_time"):
            if getattr(self, name) <= 0:
                raise ValueError(f"RigPlant.{name} must be > 0 s, got {getattr(self, name)!r}")
        if self.force_scale[0] <= 0 or self.lag[0] <= 0 or self.slew[0] <= 0 or self.drag_scale[0] <= 0:
            raise ValueError("RigPlant.force_scale, lag, slew and drag_scale ranges must be > 0")
        if self.burst_frames[0] < 1 or self.outlier_fraction[1] >= 1 or self.dropout > 1:
            raise ValueError(
                f"RigPlant: burst_frames must be >= 1 frame, outlier_fraction < 1 and dropout <= 1, got "
                f"{self.burst_frames!r}, {self.outlier_fraction!r}, {self.dropout!r}"
            )

    def domain(self, radius: float, weight: float) -> DomainRandomization:
        """The per-trial ranges the nominal sampler draws (radius and weight are the sample's nominal ones)."""
        return DomainRandomization(
            radius=(radius, radius),
            weight=(weight, weight),
            drag_scale=self.drag_scale,
            force_scale=self.force_scale,
            calibration_position=self.calibration_position,
            calibration_strength=self.calibration_strength,
            calibration_direction=self.calibration_direction,
            last_coil_error=self.last_coil_error,
            lag=self.lag,
            coupling=self.coupling,
            pixel_std=(self.pixel_std, self.pixel_std),
            dropout=(self.dropout, self.dropout),
            outlier=(0.0, 0.0),  # the rig's outliers come in bursts (per-update stage)
            latency_frames=self.latency_frames,
        )

    def burst_start_probability(self, fraction: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-frame probability that a burst starts, for a long-run outlier ``fraction``."""
        mean_len = 0.5 * (self.burst_frames[0] + self.burst_frames[1])
        f = np.asarray(fraction, dtype=float)
        return f / (mean_len * (1.0 - f))


FOUR_COIL_RIG = RigPlant(
    calibration_position=1.0e-3,
    calibration_strength=0.04,
    calibration_direction=math.radians(1.5),
    near_field_strength=0.0,
)
"""The rig plant of a system with fewer than five coils: no coil under the workspace, so no near-field
source; the calibration error spread evenly over the coils' dipoles (median R^2 0.994)."""


def n_step_uniforms(n_cameras: int) -> int:
    """Extra uniforms per trial and update on the rig plant: per camera two for the bias
    noise, one for a burst start, one for its length, two for its displacement; four for the flow."""
    return 6 * n_cameras + 4


def n_reset_uniforms(n_cameras: int) -> int:
    """Extra uniforms per episode on the rig plant (after the nominal reset block)."""
    return 2 * n_cameras + 10


@dataclass
class RigDraws:
    """The rig-only parameters of M episodes (leading dimension M, SI)."""

    slew: NDArray[np.float64]
    weight_ramp: NDArray[np.float64]
    bias_std: NDArray[np.float64]
    bias: NDArray[np.float64]
    """Starting pixel bias (M, C, 2) (px), from the stationary distribution."""
    burst_p: NDArray[np.float64]
    flow: NDArray[np.float64]
    """Starting background flow (M, 3) (m/s), from the stationary distribution."""
    near_field: NDArray[np.float64]
    """The near-field source's moment (M, 3) as a fraction of the last coil's calibrated moment."""


def sample_rig(u: NDArray[np.float64], rig: RigPlant, n_cameras: int) -> RigDraws:
    """The rig-only parameters from the episodes' extra uniforms ``u`` (M, :func:`n_reset_uniforms`)."""
    m, c = u.shape[0], n_cameras
    slew = uniform_between(u[:, 0], rig.slew)
    ramp = rig.weight_ramp * (2.0 * u[:, 1] - 1.0)
    bias_std = uniform_between(u[:, 2], rig.bias_std)
    frac = uniform_between(u[:, 3], rig.outlier_fraction)
    bias = bias_std[:, None, None] * standard_normals(u[:, 4 : 4 + 2 * c]).reshape(m, c, 2)
    flow = rig.flow_std * standard_normals(u[:, 4 + 2 * c : 7 + 2 * c])
    near = rig.near_field_strength * standard_normals(u[:, 7 + 2 * c : 10 + 2 * c])
    return RigDraws(
        slew=slew,
        weight_ramp=ramp,
        bias_std=bias_std,
        bias=bias,
        burst_p=rig.burst_start_probability(frac),
        flow=flow,
        near_field=near,
    )


def last_coil_strength(source_moments: NDArray[np.float64], source_coil: NDArray[np.int64]) -> float:
    """The summed moment strength of the last coil's dipoles (A m^2/A): what the near-field
    source's moment is a fraction of."""
    last = source_coil == int(np.max(source_coil))
    return float(np.sum(np.linalg.norm(source_moments[last], axis=1)))


def near_field_position(
    source_positions: NDArray[np.float64], workspace: NDArray[np.float64], depth: float
) -> NDArray[np.float64]:
    """Where the last coil's near-field source sits (m): ``depth`` outside the workspace point nearest
    the centroid of that coil's dipoles ``source_positions`` (K, 3), toward the centroid (never past it).

    For the bundled 5-coil system (coil 5 at z = -45 mm under a floor at z = 0) and the default 8 mm
    that is (0, 0, -8) mm: near the coil's upper windings, under the workspace floor.
    """
    c = np.mean(np.asarray(source_positions, dtype=float), axis=0)
    q = np.clip(c, workspace[:, 0], workspace[:, 1])
    gap = math.hypot(*(c - q))
    if gap == 0.0:
        raise ValueError(f"the last coil's dipoles' centroid {(c * 1e3).tolist()} mm lies inside the workspace")
    return q + (c - q) * (min(depth, gap) / gap)


def calibration_r2(
    nominal_positions: NDArray[np.float64],
    nominal_moments: NDArray[np.float64],
    true_positions: NDArray[np.float64],
    true_moments: NDArray[np.float64],
    source_coil: NDArray[np.int64],
    workspace: NDArray[np.float64],
    current_limit: float,
    rng: np.random.Generator,
    n_points: int = 400,
) -> float:
    """R^2 of the nominal dipole model against the true field, as a calibration fit would report it.

    The "measurements" are the true field at ``n_points`` uniform points of the workspace (m),
    each with uniform random currents within +-``current_limit`` (A); R^2 = 1 - SS_res / SS_tot
    over all field components.
    """
    n_coils = int(source_coil.max()) + 1
    lo, hi = workspace[:, 0], workspace[:, 1]
    pts = lo + (hi - lo) * rng.random((n_points, 3))
    cur = current_limit * (2.0 * rng.random((n_points, n_coils)) - 1.0)
    b_true = np.empty((n_points, 3))
    b_nom = np.empty((n_points, 3))
    coil = np.ascontiguousarray(source_coil, dtype=np.int64)
    for k in range(n_points):
        b_true[k] = actuation_at(pts[k], true_positions, true_moments, coil, n_coils)[:3] @ cur[k]
        b_nom[k] = actuation_at(pts[k], nominal_positions, nominal_moments, coil, n_coils)[:3] @ cur[k]
    ss_res = float(np.sum((b_true - b_nom) ** 2))
    ss_tot = float(np.sum((b_true - b_true.mean(axis=0)) ** 2))
    return 1.0 - ss_res / ss_tot
