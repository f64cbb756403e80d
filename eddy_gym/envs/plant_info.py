"""Privileged information: each trial's true plant parameters, for ``info["plant"]`` and teachers.

A simulator knows what a rig never tells its controller: the trial's force gain, weight, drag,
coil lag, camera latency, noise and calibration error. ``info["plant"]`` carries them (simulation
only); the env's ``privileged=True`` also appends them to the observation, normalised, for
teachers and critics in training (a model whose input needs them cannot run on a rig: its
observation layout says so, and every runner checks the layout).

| key | unit | meaning | observation scale |
| --- | --- | --- | --- |
| ``force_scale`` | - | magnetic force gain relative to the nominal model (the drawn gain times the drawn radius's polarisability ratio) | 1 |
| ``weight_N`` | N | the weight the slow drift is centred on | the nominal sample's weight |
| ``drag_scale`` | - | the drag model's multiplier (1: nominal) | 1 |
| ``lag_s`` | s | coil current time constant | 100 ms |
| ``latency_s`` | s | camera latency (whole control periods) | 100 ms |
| ``slew_A_per_s`` | A/s | coil current slew limit | 1000 A/s |
| ``pixel_std_px`` | px | camera pixel noise (standard deviation) | 1 px |
| ``dropout`` | - | per-camera probability a frame misses the sphere | 0.05 |
| ``outlier`` | - | per-camera probability a frame's detection is an outlier | 0.01 |
| ``radius_m`` | m | sphere radius | 10 mm |
| ``calibration_error`` | - | relative size of the field sources' moment error, ``|M - M_cal| / |M_cal|`` (Frobenius) | 0.1 |
| ``weight_ramp_N_per_s`` | N/s | the rig plant's weight ramp (0 on the nominal plant) | 1e-8 N/s |
| ``bias_std_px`` | px | the rig plant's slow camera bias (0 on the nominal plant) | 1 px |
| ``burst_p`` | - | the rig plant's outlier-burst probability per frame (0 on the nominal plant) | 0.001 |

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
    PlantField("weight_N", 0.0, "N"),  # 0: the nominal sample's weight, known per simulation
    PlantField("drag_scale", 1.0, "-"),
    PlantField("lag_s", 0.1, "s"),
    PlantField("latency_s", 0.1, "s"),
    PlantField("slew_A_per_s", 1000.0, "A/s"),
    PlantField("pixel_std_px", 1.0, "px"),
    PlantField("dropout", 0.05, "-"),
    PlantField("outlier", 0.01, "-"),
    PlantField("radius_m", 0.01, "m"),
    PlantField("calibration_error", 0.1, "-"),
    PlantField("weight_ramp_N_per_s", 1e-8, "N/s"),
    PlantField("bias_std_px", 1.0, "px"),
    PlantField("burst_p", 0.001, "-"),
)
"""Every privileged parameter, in observation order."""
PLANT_KEYS = tuple(f.key for f in PLANT_FIELDS)


def observation_fields(nominal_weight: float) -> list[tuple[str, int, float]]:
    """The observation's extra fields (name, size, scale) for the privileged parameters."""
    return [(f"plant_{f.key}", 1, f.scale or float(nominal_weight)) for f in PLANT_FIELDS]


def plant_parameters(
    episode: np.ndarray, nominal_scale: float, dt: float, calibrated_moments: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The privileged parameters (M, len(PLANT_KEYS)) of episode records ``episode`` (M,), SI.

    :param nominal_scale: the force scale of the nominal model (the nominal polarisability times the
        force law's factor); the plant's ``scale`` divided by it is ``force_scale``
    :param dt: control period (s): latency is kept in whole periods
    :param calibrated_moments: the calibration's source moments (S, 3), against which the error is sized
    """
    ep = episode
    diff = ep["src_mom"] - calibrated_moments[None]
    norm = float(np.linalg.norm(calibrated_moments)) or 1.0
    columns = {
        "force_scale": ep["scale"] / nominal_scale,
        "weight_N": ep["weight_nominal"],
        "drag_scale": ep["drag_scale"],
        "lag_s": ep["lag"],
        "latency_s": ep["latency_frames"] * dt,
        "slew_A_per_s": ep["slew"],
        "pixel_std_px": ep["pixel_std"],
        "dropout": ep["dropout"],
        "outlier": ep["outlier"],
        "radius_m": ep["radius"],
        "calibration_error": np.sqrt(np.einsum("mij,mij->m", diff, diff)) / norm,
        "weight_ramp_N_per_s": ep["weight_ramp"],
        "bias_std_px": ep["bias_std"],
        "burst_p": ep["burst_p"],
    }
    return np.stack([np.asarray(columns[k], dtype=np.float64) for k in PLANT_KEYS], axis=1)
