"""The network of a Stable-Baselines3 ``.zip`` model as an :class:`agents.trained_policy.Actor`.

Imports torch (through SB3). A ``.zip`` holds pickled Python objects: load only files you trust.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.algorithms import algorithm_class
from agents.trained_policy import ModelFileError

__all__ = ["Sb3Actor"]


class Sb3Actor:
    """Deterministic actions of an SB3 model; keeps a recurrent policy's state per row.

    :param path: the ``.zip`` file
    :param metadata: the model's metadata (its ``algorithm`` picks the class)
    """

    def __init__(self, path: Path, metadata: Mapping[str, Any]) -> None:
        cls = algorithm_class(metadata["algorithm"])
        try:
            self.model = cls.load(str(path), device="cpu")
        except Exception as exc:  # noqa: BLE001 - a corrupt zip fails in many ways; say which, in one line
            raise ModelFileError(
                f"cannot load {str(path)!r} as a {metadata['algorithm']} model: {type(exc).__name__}: {exc}"
            ) from None
        self.recurrent = metadata["algorithm"] == "recurrent-ppo"
        self._state: Any = None
        self._rows = 0

    @classmethod
    def of_model(cls, model: Any, algorithm: str) -> Sb3Actor:
        """The actor of a model in memory (the one being trained)."""
        actor = cls.__new__(cls)
        actor.model, actor.recurrent, actor._state, actor._rows = model, algorithm == "recurrent-ppo", None, 0
        return actor

    @property
    def observation_size(self) -> int:
        return int(np.prod(self.model.observation_space.shape))

    @property
    def action_size(self) -> int:
        return int(np.prod(self.model.action_space.shape))

    def __call__(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> NDArray[np.float32]:
        if not self.recurrent:
            action, _ = self.model.predict(obs, deterministic=True)
            return np.asarray(action, dtype=np.float32)
        if len(obs) != self._rows:
            self._state, self._rows = None, len(obs)
        action, self._state = self.model.predict(
            obs, state=self._state, episode_start=np.asarray(starts, dtype=bool), deterministic=True
        )
        return np.asarray(action, dtype=np.float32)
