"""Plant identification from one trial's telemetry: force scale, weight, drag scale, current lag
and camera latency (the model and the method: :mod:`eddy_gym.identification.identify`)."""

from __future__ import annotations

from eddy_gym.identification.identify import (
    MIN_DURATION_S,
    MIN_VALID_FRACTION,
    PARAMETERS,
    WINDOW_S,
    Estimate,
    Identification,
    fit_lag,
    identify,
    identify_file,
    lag_targets,
    load_rig_telemetry,
    write_parameters,
)

__all__ = [
    "PARAMETERS",
    "Estimate",
    "Identification",
    "identify",
    "identify_file",
    "load_rig_telemetry",
    "fit_lag",
    "lag_targets",
    "write_parameters",
    "MIN_DURATION_S",
    "MIN_VALID_FRACTION",
    "WINDOW_S",
]
