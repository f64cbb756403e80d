"""The sample: a hollow aluminium sphere, part-filled with water, in a water bath.

Nearly neutrally buoyant (paper, "Sample Preparation"): its effective weight
(weight minus buoyancy) is tens of uN; 56 uN is the paper's sample.  Its
inertia is the displaced water's mass (it is nearly neutrally buoyant) plus
the added mass of a sphere in a fluid, ``0.5 rho V``.  Drag follows the
Schiller-Naumann correlation, valid for Re < 1000: at the 1-5 mm/s of
tracking (Re 20-100) it is 2-4.6x Stokes' law, and it sets the ~25 mm/s
terminal velocity of a falling sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.physics import sphere_alpha

__all__ = [
    "SphereSample",
    "DEFAULT_RADIUS",
    "ALUMINIUM_CONDUCTIVITY",
    "WATER_DENSITY",
    "WATER_VISCOSITY",
    "drag_force",
    "inertial_mass",
    "drag_coefficient",
    "stokes_drag_coefficient",
]

DEFAULT_RADIUS = 0.010
"""The default sample's radius (m), assumed: the paper does not state its samples' radius."""
ALUMINIUM_CONDUCTIVITY = 3.5e7
"""Electrical conductivity of aluminium (S/m)."""
WATER_DENSITY = 998.2
"""Water at 20 C (kg/m^3)."""
WATER_VISCOSITY = 1.0016e-3
"""Dynamic viscosity of water at 20 C (Pa s)."""


@dataclass(frozen=True)
class SphereSample:
    """The floating sphere.

    :param radius: outer radius a (m); 10 mm is assumed (the paper does not state its
        samples' radius)
    :param conductivity: shell conductivity sigma (S/m); aluminium 3.5e7. The gain is
        that of a solid sphere, assuming the shell is several skin depths (0.71 mm) thick
        (the paper says only "hollow aluminum sphere" and gives no wall thickness)
    :param weight: effective weight, weight minus buoyancy (N, acting down)
    :param fluid_density: rho (kg/m^3)
    :param viscosity: dynamic viscosity mu (Pa s)
    """

    radius: float = DEFAULT_RADIUS
    conductivity: float = ALUMINIUM_CONDUCTIVITY
    weight: float = 56e-6
    fluid_density: float = WATER_DENSITY
    viscosity: float = WATER_VISCOSITY

    def __post_init__(self) -> None:
        for name in ("radius", "conductivity", "fluid_density", "viscosity"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not math.isfinite(self.weight):
            raise ValueError(f"weight must be finite (N), got {self.weight!r}")

    @property
    def volume(self) -> float:
        """Sphere volume (m^3)."""
        return 4.0 / 3.0 * math.pi * self.radius**3

    @property
    def mass(self) -> float:
        """Inertial mass: displaced water plus added mass 0.5 rho V (kg)."""
        return float(inertial_mass(self.radius, self.fluid_density))

    def alpha(self, frequency: float) -> float:
        """alpha = Re(g)/2 at the drive frequency (A m^2/T)."""
        return float(sphere_alpha(self.radius, self.conductivity, frequency))


def inertial_mass(radius: ArrayLike, fluid_density: float = WATER_DENSITY) -> NDArray[np.float64]:
    """Inertial mass of a nearly neutrally buoyant sphere (kg): the displaced fluid's mass plus the
    added mass 0.5 rho V, i.e. 1.5 rho (4/3) pi a^3 for radius a (m)."""
    return 1.5 * fluid_density * (4.0 / 3.0 * math.pi * np.asarray(radius, dtype=float) ** 3)


def stokes_drag_coefficient(radius: float, viscosity: float = WATER_VISCOSITY) -> float:
    """Stokes' linear drag coefficient 6 pi mu a (N s/m): the paper's drag equation (Stokes' law)."""
    return 6.0 * math.pi * viscosity * radius


def drag_coefficient(
    speed: ArrayLike, radius: float, viscosity: float = WATER_VISCOSITY, density: float = WATER_DENSITY
) -> NDArray[np.float64]:
    """Schiller-Naumann drag coefficient c(|v|) (N s/m) with F_drag = -c v.

    ``c = 6 pi mu a (1 + 0.15 Re^0.687)``, ``Re = rho |v| 2a / mu``.
    """
    re = density * np.abs(np.asarray(speed, dtype=float)) * 2.0 * radius / viscosity
    return stokes_drag_coefficient(radius, viscosity) * (1.0 + 0.15 * re**0.687)


def drag_force(
    velocity: ArrayLike, radius: float, viscosity: float = WATER_VISCOSITY, density: float = WATER_DENSITY
) -> NDArray[np.float64]:
    """Drag force (N), shape (..., 3), opposing ``velocity`` (..., 3) (m/s)."""
    v = np.asarray(velocity, dtype=float)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return -drag_coefficient(speed, radius, viscosity, density) * v
