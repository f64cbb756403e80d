"""eddy-gym: closed-loop eddy-current manipulation of a conductive sphere.

Physics kernels (:mod:`eddy_gym.physics`), calibrated coil systems
(:mod:`eddy_gym.calibration`) and, on top of them, the water-bath plant and
the Gymnasium environments.  SI units inside (m, s, A, T, N).
"""

from eddy_gym.calibration import CoilSystem, load_system

__version__ = "0.1.0"

__all__ = ["CoilSystem", "load_system", "__version__"]
