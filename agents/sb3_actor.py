"""The network of a Stable-Baselines3 ``.zip`` model as an :class:`agents.trained_policy.Actor`.

Imports torch (through SB3). A ``.zip`` holds pickled Python objects: load only files you trust.
A plain MLP actor-critic policy (PPO's ``MlpPolicy``) is evaluated by
:class:`agents.mlp_actor.FixedOrderMlp`, whose actions do not depend on the batch, the thread
count or the CPU's BLAS kernels; other networks run in torch, on one thread.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.algorithms import algorithm_class
from agents.mlp_actor import FixedOrderMlp, UnsupportedNetwork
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
        self.fixed_order = _fixed_order(self.model, self.recurrent)

    @classmethod
    def of_model(cls, model: Any, algorithm: str) -> Sb3Actor:
        """The actor of a model in memory (the one being trained)."""
        actor = cls.__new__(cls)
        actor.model, actor.recurrent, actor._state, actor._rows = model, algorithm == "recurrent-ppo", None, 0
        actor.fixed_order = _fixed_order(model, actor.recurrent)  # a snapshot of the weights as they are now
        return actor

    @property
    def row_invariant(self) -> bool:
        """Whether a row's action depends on that row alone (the fixed-order MLP), so a batch may be
        run in one call."""
        return self.fixed_order is not None

    @property
    def observation_size(self) -> int:
        return int(np.prod(self.model.observation_space.shape))

    @property
    def action_size(self) -> int:
        return int(np.prod(self.model.action_space.shape))

    def __call__(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> NDArray[np.float32]:
        if self.fixed_order is not None:
            return self.fixed_order(obs)
        with _one_torch_thread():
            if not self.recurrent:
                action, _ = self.model.predict(obs, deterministic=True)
                return np.asarray(action, dtype=np.float32)
            if len(obs) != self._rows:
                self._state, self._rows = None, len(obs)
            action, self._state = self.model.predict(
                obs, state=self._state, episode_start=np.asarray(starts, dtype=bool), deterministic=True
            )
        return np.asarray(action, dtype=np.float32)


def _fixed_order(model: Any, recurrent: bool) -> FixedOrderMlp | None:
    """The model's actor as a :class:`FixedOrderMlp`, or None where only torch can run it."""
    if recurrent:
        return None
    try:
        return FixedOrderMlp.from_policy(model.policy, model.action_space)
    except UnsupportedNetwork:
        return None


@contextlib.contextmanager
def _one_torch_thread() -> Iterator[None]:
    """torch on one intra-op thread for the call (its kernels split sums by thread), restored after."""
    import torch

    before = torch.get_num_threads()
    if before != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if before != 1:
            torch.set_num_threads(before)
