"""Privileged information: each trial's true plant parameters, for ``info["plant"]`` and teachers.

A simulator knows what a rig never tells its controller: the trial's force gain, weight, drag,
coil lag, camera latency, noise and calibration error. ``info["plant"]`` carries them (simulation
only); the env's ``privileged=True`` also appends them to the observation, normalised, for
teachers and critics in training (a model whose input needs them cannot run on a rig: its
observation layout says so, and every runner checks the layout).

| key | unit | meaning | observation scale |
| --- | --- | --- | --- |
| ``force_scale`` | - | the drawn multiplier of the magnetic force (the ``plant_set`` key of that name) | 1 |
| ``force_gain`` | - | the force relative to the nominal model's: ``force_scale`` times the drawn radius's polarisability over the nominal one (what the force-scale observer estimates) | 1 |
| ``weight_N`` | N | the weight the slow drift is centred on | 100 uN |
| ``drag_scale`` | - | the drag model's multiplier (1: nominal) | 1 |
| ``lag_s`` | s | coil current time constant | 100 ms |
| ``latency_s`` | s | camera latency (whole control periods) | 100 ms |
| ``slew_A_per_s`` | A/s | coil current slew limit | 1000 A/s |
| ``pixel_std_px`` | px | camera pixel noise (standard deviation) | 1 px |
| ``dropout`` | - | per-camera probability a frame misses the sphere | 0.05 |
| ``outlier`` | - | per-camera probability a frame's detection is an outlier | 0.01 |
| ``radius_m`` | m | sphere radius | 10 mm |
| ``mass_kg`` | kg | sphere mass | 10 g |
| ``coupling`` | - | size of the coil cross-coupling, ``|C - I|`` (Frobenius; 0: none) | 0.1 |
| ``calibration_error`` | - | relative size of the field sources' moment error, ``|M - M_cal| / |M_cal|`` (Frobenius) | 0.1 |
| ``weight_ramp_N_per_s`` | N/s | the rig plant's weight ramp (0 on the nominal plant) | 1e-8 N/s |
| ``bias_std_px`` | px | the rig plant's slow camera bias (0 on the nominal plant) | 1 px |
| ``burst_p`` | - | the rig plant's outlier-burst probability per frame (0 on the nominal plant) | 0.001 |

Not included: the rig plant's background flow, which changes within an episode (a state, not a
parameter).

The keys that have a ``--plant-set`` parameter use its name. Field names in the observation are
``plant_<key>``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["PlantField", "PLANT_FIELDS", "PLANT_KEYS", "plant_parameters", "observation_fields"]


@dataclass(frozen=True)
class PlantField:
    """One privileged parameter: its ``info["plant"]`` key, the value that reads 1 in the observation, its unit."""

    key: str
    scale: float
    unit: str


PLANT_FIELDS: tuple[PlantField, ...] = (
    PlantField("force_scale", 1.0, "-"),
    PlantField("force_gain", 1.0, "-"),
    PlantField("weight_N", 1e-4, "N"),
    PlantField("drag_scale", 1.0, "-"),
    PlantField("lag_s", 0.1, "s"),
    PlantField("latency_s", 0.1, "s"),
    PlantField("slew_A_per_s", 1000.0, "A/s"),
    PlantField("pixel_std_px", 1.0, "px"),
    PlantField("dropout", 0.05, "-"),
    PlantField("outlier", 0.01, "-"),
    PlantField("radius_m", 0.01, "m"),
    PlantField("mass_kg", 0.01, "kg"),
    PlantField("coupling", 0.1, "-"),
    PlantField("calibration_error", 0.1, "-"),
    PlantField("weight_ramp_N_per_s", 1e-8, "N/s"),
    PlantField("bias_std_px", 1.0, "px"),
    PlantField("burst_p", 0.001, "-"),
)
"""Every privileged parameter, in observation order."""
PLANT_KEYS = tuple(f.key for f in PLANT_FIELDS)


def observation_fields() -> list[tuple[str, int, float]]:
    """The observation's extra fields (name, size, scale) for the privileged parameters."""
    return [(f"plant_{f.key}", 1, f.scale) for f in PLANT_FIELDS]


def plant_parameters(
    episode: np.ndarray,
    polarisability: NDArray[np.float64],
    nominal_polarisability: float,
    force_factor: float,
    dt: float,
    calibrated_moments: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The privileged parameters (M, len(PLANT_KEYS)) of episode records ``episode`` (M,), SI.

    :param polarisability: each episode's sphere polarisability (M,) (A m^2/T), from its drawn radius
    :param nominal_polarisability: the nominal sphere's (A m^2/T)
    :param force_factor: the force law's factor (the plant's ``scale`` is polarisability x factor x
        ``force_scale``)
    :param dt: control period (s): latency is kept in whole periods
    :param calibrated_moments: the calibration's source moments, against which the error is sized, with a
        zero row for the near-field source the true field adds (S + 1, 3)
    """
    ep = episode
    diff = ep["src_mom"] - calibrated_moments[None]
    norm = float(np.linalg.norm(calibrated_moments)) or 1.0
    n_coils = ep["coupling"].shape[1]
    off = ep["coupling"] - np.eye(n_coils)[None]
    columns = {
        "force_scale": ep["scale"] / (np.asarray(polarisability, dtype=float) * force_factor),
        "force_gain": ep["scale"] / (nominal_polarisability * force_factor),
        "weight_N": ep["weight_nominal"],
        "drag_scale": ep["drag_scale"],
        "lag_s": ep["lag"],
        "latency_s": ep["latency_frames"] * dt,
        "slew_A_per_s": ep["slew"],
        "pixel_std_px": ep["pixel_std"],
        "dropout": ep["dropout"],
        "outlier": ep["outlier"],
        "radius_m": ep["radius"],
        "mass_kg": ep["mass"],
        "coupling": np.sqrt(np.einsum("mij,mij->m", off, off)),
        "calibration_error": np.sqrt(np.einsum("mij,mij->m", diff, diff)) / norm,
        "weight_ramp_N_per_s": ep["weight_ramp"],
        "bias_std_px": ep["bias_std"],
        "burst_p": ep["burst_p"],
    }
    return np.stack([np.asarray(columns[k], dtype=np.float64) for k in PLANT_KEYS], axis=1)
