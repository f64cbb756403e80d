"""eddy-gym: closed-loop eddy-current manipulation of a conductive sphere.

Physics kernels (:mod:`eddy_gym.physics`), calibrated coil systems
(:mod:`eddy_gym.calibration`), the water-bath plant, cameras, trajectories and
the Gymnasium environments ``EddySphere-5coil-v0`` / ``EddySphere-4coil-v0``,
registered on import.  SI units inside (m, s, A, T, N).

Importing this package registers the envs and nothing heavier: the env
classes and the compiled kernels load on first use, so ``import
eddy_gym.physics`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

from eddy_gym._moved import install as _install_moved_paths
from eddy_gym.envs.registration import ENV_IDS, register_envs
from eddy_gym.kernels import cache as _kernel_cache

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

_LAZY = {
    "CoilSystem": "eddy_gym.calibration",
    "load_system": "eddy_gym.calibration",
    "EddySphereEnv": "eddy_gym.envs.eddy_sphere",
    "EddySphereVectorEnv": "eddy_gym.envs.vector",
}

_install_moved_paths()  # the old flat module paths, with a DeprecationWarning
register_envs()
_kernel_cache.refresh()  # before any kernel loads from numba's cache: drop caches older than the sources
_kernel_cache.lock_cache_saves()  # several processes may compile at once: one save at a time
_kernel_cache.tag_symbol_names()  # specialisations compiled in different processes never share a symbol
_kernel_cache.default_opt_level()  # LLVM -O1 unless NUMBA_OPT is set: a first run compiles in half the time


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    # submodules used as attributes (eddy_gym.sensing.cameras.CameraNoise) after a plain `import eddy_gym`
    try:
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
