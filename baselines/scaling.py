"""The internal unit scale of the controllers' optimisation problems.

The allocator, the island finder and the open-loop planner solve for forces
of tens of micronewtons and stiffnesses of a few mN/m; in SI those numbers
sit near the solvers' tolerances, so inside the solvers forces are in uN and
stiffnesses in mN/m.  Inputs and outputs stay SI.
"""

FORCE_SCALE = 1e6
"""Solver force units per newton (uN)."""
STIFFNESS_SCALE = 1e3
"""Solver stiffness units per N/m (mN/m)."""
