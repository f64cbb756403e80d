"""The controller's fixed nominal model (the paper's): it does not know the plant's true parameters.

| quantity | value | source |
| --- | --- | --- |
| calibration | the system's nominal file (bundled stand-in or given) | paper: calibrated dipole model |
| sphere | 10 mm aluminium, alpha from `sphere_alpha` at the system frequency | paper: hollow aluminium sphere; the 10 mm radius is assumed (the paper does not state it) |
| weight | 56 uN down | paper (the "56 uN sample" of its reference-current figure) |
| mass | 1.5 rho V (displaced water + added mass) | as the plant |
| drag | Stokes, 6 pi mu a | paper (its drag equation, Stokes' law; the plant's true drag is 2-4x higher) |
| force law | ``"correct"`` (alpha [B]_f G5) | docs/physics.md |
| coil lag / slew | 100 ms / 1000 A/s | as the nominal actuators (assumed; the paper gives no values) |
| camera latency | 1 frame, measurement noise 0.15 mm per axis | assumed (the paper states neither) |

Fixed and documented; not tuned per experiment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.kernels.fastfield import SourceArrays, source_arrays
from eddy_gym.physics import convention_factor
from eddy_gym.plant.actuators import ActuatorParams
from eddy_gym.plant.sample import SphereSample, stokes_drag_coefficient
from eddy_gym.renamed import renamed_fields
from eddy_gym.sensing.cameras import CameraNoise

__all__ = ["NominalModel"]


@renamed_fields(slew_rate="slew")
@dataclass(frozen=True)
class NominalModel:
    """What the controller believes (SI)."""

    system: CoilSystem
    alpha: float
    weight: float
    mass: float
    drag: float
    force_convention: str
    lag: float
    slew: float
    latency_frames: int
    measurement_std: float

    @classmethod
    def paper(
        cls,
        system: str | CoilSystem,
        force_convention: str = "correct",
        sample: SphereSample | None = None,
        actuator: ActuatorParams | None = None,
        camera: CameraNoise | None = None,
        measurement_std: float = 1.5e-4,
    ) -> NominalModel:
        """The paper's controller model for a coil system.

        The sphere, actuator and camera defaults are the plant's documented nominal
        values (:class:`~eddy_gym.plant.sample.SphereSample`, :class:`~eddy_gym.plant.actuators.ActuatorParams`,
        :class:`~eddy_gym.sensing.cameras.CameraNoise`), read from there, not copied.
        """
        system = load_system(system)
        sample = sample or SphereSample()
        actuator = actuator or ActuatorParams()
        camera = camera or CameraNoise()
        convention_factor(force_convention)  # validates
        return cls(
            system=system,
            alpha=sample.alpha(system.frequency),
            weight=sample.weight,
            mass=sample.mass,
            drag=stokes_drag_coefficient(sample.radius, sample.viscosity),
            force_convention=force_convention,
            lag=actuator.lag,
            slew=actuator.slew,
            latency_frames=int(camera.latency_frames),
            measurement_std=measurement_std,
        )

    @property
    def scale(self) -> float:
        """alpha x convention factor: the force is ``scale * G B``."""
        return convention_factor(self.force_convention) * self.alpha

    @property
    def sources(self) -> SourceArrays:
        return source_arrays(self.system)

    @property
    def hover_force(self) -> np.ndarray:
        """Magnetic force that balances the nominal weight (N)."""
        return np.array([0.0, 0.0, self.weight])
