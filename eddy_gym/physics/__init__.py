"""Physics kernels: sphere gain, point-dipole field/gradient/Hessian, induced-dipole force.

Pure numpy functions, SI units, no state.  See docs/physics.md for the
derivations and the corrections to the paper.
"""

from eddy_gym.physics.dipole import dipole_field, dipole_gradient, dipole_hessian
from eddy_gym.physics.force import (
    FORCE_CONVENTIONS,
    ForceConvention,
    convention_factor,
    force_jacobian_position,
    force_matrix,
    gradient5,
    gradient_from5,
    induced_force,
)
from eddy_gym.physics.sphere import MU0, propagation_constant, skin_depth, sphere_alpha, sphere_gain

__all__ = [
    "MU0",
    "FORCE_CONVENTIONS",
    "ForceConvention",
    "convention_factor",
    "dipole_field",
    "dipole_gradient",
    "dipole_hessian",
    "force_jacobian_position",
    "force_matrix",
    "gradient5",
    "gradient_from5",
    "induced_force",
    "propagation_constant",
    "skin_depth",
    "sphere_alpha",
    "sphere_gain",
]
