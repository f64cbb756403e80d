"""The internal unit scale of the controllers' optimisation problems.

The allocator, the island finder and the open-loop planner solve for forces
of tens of micronewtons and stiffnesses of a few mN/m; in SI those numbers
sit near the solvers' tolerances, so inside the solvers forces are in uN and
stiffnesses in mN/m.  Inputs and outputs stay SI.

(This is not the plant's force gain ``force_scale`` nor the force level's
newtons per action unit: the solver's units have names of their own.)
"""

from eddy_gym.renamed import renamed_constants

__all__ = ["SOLVER_UNITS_PER_NEWTON", "SOLVER_UNITS_PER_N_PER_M"]

SOLVER_UNITS_PER_NEWTON = 1e6
"""Solver force units per newton (uN)."""
SOLVER_UNITS_PER_N_PER_M = 1e3
"""Solver stiffness units per N/m (mN/m)."""

__getattr__ = renamed_constants(
    __name__, globals(), FORCE_SCALE="SOLVER_UNITS_PER_NEWTON", STIFFNESS_SCALE="SOLVER_UNITS_PER_N_PER_M"
)
