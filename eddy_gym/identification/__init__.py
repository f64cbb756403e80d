"""Plant identification: force scale, weight, drag scale, current lag and camera latency fitted to
one trial's telemetry, or pooled over several (the model and the method: :mod:`eddy_gym.identification.identify`).

- :mod:`~eddy_gym.identification.rig_telemetry`: the input, only what a rig records, checked.
- :mod:`~eddy_gym.identification.lag`: the coil drivers' lag, slew limit and coupling.
- :mod:`~eddy_gym.identification.regression`: the windowed prediction-error regression.
- :mod:`~eddy_gym.identification.calibration_error`: a calibration-error model fitted beside them.
- :mod:`~eddy_gym.identification.identify`: :func:`identify`, its result and the JSON output.
"""

from __future__ import annotations

from eddy_gym.identification.identify import (
    CALIBRATION_CHOICES,
    PARAMETERS,
    WINDOW_S,
    Estimate,
    Identification,
    identify,
    identify_file,
    identify_files,
    pool,
    write_parameters,
)
from eddy_gym.identification.lag import fit_lag, lag_targets
from eddy_gym.identification.rig_telemetry import MIN_DURATION_S, MIN_VALID_FRACTION, load_rig_telemetry

__all__ = [
    "PARAMETERS",
    "Estimate",
    "Identification",
    "identify",
    "identify_file",
    "identify_files",
    "pool",
    "CALIBRATION_CHOICES",
    "load_rig_telemetry",
    "fit_lag",
    "lag_targets",
    "write_parameters",
    "MIN_DURATION_S",
    "MIN_VALID_FRACTION",
    "WINDOW_S",
]
