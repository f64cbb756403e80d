"""The PID + SQP controller's loop tuning: the filter's noise model and the PID's bandwidth.

Three numbers set how hard the controller believes its cameras and how fast it closes the loop:
the EKF's position-measurement noise (its ``R``), its process noise (white acceleration, its
``Q``, which also stands for every force the nominal model does not know) and the PID's
closed-loop bandwidth. :data:`TUNINGS` names two sets:

* ``paper``: the paper's controller as the paper describes it (0.15 mm measurement noise per
  axis, process noise (2 mm/s^2)^2 s, 0.4 Hz). The default, so that the paper's experiment is
  reproduced with the paper's controller.
* ``tuned``: three times the measurement noise (0.45 mm), nine times the process noise
  ((6 mm/s^2)^2 s) and 0.55 Hz. The filter leans less on each frame and follows forces its model
  lacks sooner, and the loop rejects them faster. Chosen on validation seeds under the ``wide``
  randomization (camera noise drawn up to 2 px, a calibration error that makes the force model
  wrong by a position-dependent pattern), from a grid of the three numbers; it also tracks better
  on the nominal plant and on the rig plant (docs/results.md, "A tuned loop").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from baselines.pid import BANDWIDTH_HZ

__all__ = ["LoopTuning", "TUNINGS", "TUNING_NAMES", "loop_tuning"]


@dataclass(frozen=True)
class LoopTuning:
    """The loop's noise model and speed (SI).

    :param measurement_std: the EKF's position measurement noise, standard deviation per axis (m)
    :param accel_noise: the EKF's process noise, spectral density of white acceleration ((m/s^2)^2 s)
    :param bandwidth_hz: the PID's closed-loop bandwidth (Hz)
    """

    measurement_std: float
    accel_noise: float
    bandwidth_hz: float

    def __post_init__(self) -> None:
        for name, unit in (("measurement_std", "m"), ("accel_noise", "(m/s^2)^2 s"), ("bandwidth_hz", "Hz")):
            value = getattr(self, name)
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if not (ok and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0 ({unit}), got {value!r}")

    def describe(self) -> str:
        """The three numbers as one line (SI), for run records."""
        return (
            f"measurement_std={self.measurement_std:.6g} m, accel_noise={self.accel_noise:.6g} (m/s^2)^2 s, "
            f"bandwidth_hz={self.bandwidth_hz:.6g}"
        )


TUNINGS: dict[str, LoopTuning] = {
    "paper": LoopTuning(measurement_std=1.5e-4, accel_noise=(2e-3) ** 2, bandwidth_hz=BANDWIDTH_HZ),
    "tuned": LoopTuning(measurement_std=4.5e-4, accel_noise=(6e-3) ** 2, bandwidth_hz=0.55),
}
"""The named tunings (see the module docstring)."""
TUNING_NAMES = tuple(TUNINGS)
"""Their names: ``paper`` and ``tuned``."""


def loop_tuning(tuning: str | LoopTuning) -> LoopTuning:
    """``tuning`` as a :class:`LoopTuning`: a name of :data:`TUNINGS` or one given; else a one-line error."""
    if isinstance(tuning, LoopTuning):
        return tuning
    if isinstance(tuning, str) and tuning in TUNINGS:
        return TUNINGS[tuning]
    raise ValueError(f"unknown tuning {tuning!r}; choose one of {list(TUNINGS)} or give a LoopTuning")
