"""Old module paths of ``eddy_gym`` (before its subpackages), kept importable for one version.

``import eddy_gym.sensors`` (say) still works: it warns with a :class:`DeprecationWarning` that names
the new path and returns the module at that path itself (the same module object, so patches and
``isinstance`` checks see one thing).  :data:`MOVED` is the whole list.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

__all__ = ["MOVED", "install"]

MOVED: dict[str, str] = {
    "eddy_gym.actuators": "eddy_gym.plant.actuators",
    "eddy_gym.dynamics": "eddy_gym.plant.dynamics",
    "eddy_gym.sample": "eddy_gym.plant.sample",
    "eddy_gym.randomization": "eddy_gym.plant.randomization",
    "eddy_gym.rig_plant": "eddy_gym.plant.rig",
    "eddy_gym.plant_settings": "eddy_gym.plant.settings",
    "eddy_gym.sensors": "eddy_gym.sensing.cameras",
    "eddy_gym.trajectories": "eddy_gym.tasks.trajectories",
    "eddy_gym.metrics": "eddy_gym.tasks.metrics",
    "eddy_gym.run_folder": "eddy_gym.evaluation.run_folder",
    "eddy_gym.telemetry": "eddy_gym.evaluation.telemetry",
    "eddy_gym.figures": "eddy_gym.evaluation.figures",
    "eddy_gym.benchmark_stats": "eddy_gym.evaluation.benchmark_stats",
    "eddy_gym.benchmark_tables": "eddy_gym.evaluation.benchmark_tables",
    "eddy_gym.compute_environment": "eddy_gym.evaluation.compute_environment",
    "eddy_gym.fastfield": "eddy_gym.kernels.fastfield",
    "eddy_gym.small_linalg": "eddy_gym.kernels.small_linalg",
    "eddy_gym.kernel_cache": "eddy_gym.kernels.cache",
}
"""Old module path -> new module path."""


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None  # a placeholder, replaced by the real module in exec_module

    def exec_module(self, module: ModuleType) -> None:
        warnings.warn(
            f"{module.__name__} moved to {self.new}; the old path goes in the next version",
            DeprecationWarning,
            stacklevel=2,
        )
        # the import system returns whatever sys.modules holds under the name after exec_module
        sys.modules[module.__name__] = importlib.import_module(self.new)


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        return None if new is None else importlib.util.spec_from_loader(fullname, _Alias(new))


def install() -> None:
    """Put the finder of the old paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
