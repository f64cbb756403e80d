"""eddy-gym: closed-loop eddy-current manipulation of a conductive sphere.

Physics kernels (:mod:`eddy_gym.physics`), calibrated coil systems
(:mod:`eddy_gym.calibration`), the water-bath plant, cameras, trajectories and
the Gymnasium environments ``EddySphere-5coil-v0`` / ``EddySphere-4coil-v0``,
registered on import.  SI units inside (m, s, A, T, N).
"""

from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs import ENV_IDS, EddySphereEnv, EddySphereVectorEnv, register_envs

__version__ = "0.1.0"

__all__ = [
    "ENV_IDS",
    "CoilSystem",
    "EddySphereEnv",
    "EddySphereVectorEnv",
    "load_system",
    "register_envs",
    "__version__",
]

register_envs()
