"""A trained model as an eddy-gym policy: env observations in, normalised currents out.

:class:`TrainedPolicy` runs whatever network it is given (an SB3 model from a ``.zip``, or an
ONNX file through onnxruntime) behind the model's action level: the level builds the agent's
observation from the env's (the residual level's baseline request, EKF fields, frame stack),
the observation is normalised with the statistics the model was trained with, and the level
turns the network's action into currents. It reads only the env's observation, takes batches
(one agent per row) and resets rows only when told, like every eddy-gym policy.

A model file comes with its metadata (``<model>.json`` beside a ``.zip``; embedded in an ONNX
file): :data:`METADATA_KEYS`. This module needs numpy and the baselines only; it never imports
torch (the ONNX path runs without it).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from agents.action_levels import ACTION_LEVELS, ActionLevel, ObservationOptions
from eddy_gym.policy import EnvSpec

__all__ = [
    "TrainedPolicy",
    "ObservationNormalizer",
    "Actor",
    "METADATA_KEYS",
    "read_metadata",
    "check_metadata",
    "load_policy",
    "ModelFileError",
]

METADATA_KEYS = (
    "format",
    "algorithm",
    "action_level",
    "level_kwargs",
    "observation",
    "system",
    "env_spec",
    "normalization",
)
"""Keys every model's metadata has (more are kept: training command, seed, steps, wall time, results)."""
METADATA_FORMAT = "eddy-gym-model/1"


class ModelFileError(ValueError):
    """A model file that is missing, unreadable, corrupt or incomplete."""


class Actor(Protocol):
    """The network: normalised agent observations (N, D) -> actions (N, k) in [-1, 1]."""

    def __call__(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> NDArray[np.float32]: ...


@dataclass(frozen=True)
class ObservationNormalizer:
    """SB3's ``VecNormalize`` observation transform: ``clip((o - mean) / sqrt(var + eps), -clip, clip)``."""

    mean: NDArray[np.float64] | None = None
    var: NDArray[np.float64] | None = None
    clip: float = 10.0
    epsilon: float = 1e-8

    def __call__(self, obs: NDArray[np.floating]) -> NDArray[np.float32]:
        if self.mean is None or self.var is None:
            return np.asarray(obs, dtype=np.float32)
        z = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)  # as VecNormalize
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        if self.mean is None or self.var is None:
            return {"obs": False}
        return {
            "obs": True,
            "mean": self.mean.tolist(),
            "var": self.var.tolist(),
            "clip": float(self.clip),
            "epsilon": float(self.epsilon),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], size: int) -> ObservationNormalizer:
        if not d.get("obs", False):
            return cls()
        mean, var = np.asarray(d["mean"], dtype=float), np.asarray(d["var"], dtype=float)
        if mean.shape != (size,) or var.shape != (size,) or not (np.all(np.isfinite(mean)) and np.all(var >= 0)):
            raise ModelFileError(f"normalization statistics must be {size} finite means and variances >= 0")
        return cls(mean, var, float(d.get("clip", 10.0)), float(d.get("epsilon", 1e-8)))


def check_metadata(meta: Mapping[str, Any], source: str) -> dict[str, Any]:
    """Validate a model's metadata; :class:`ModelFileError` names the first problem."""
    if not isinstance(meta, Mapping):
        raise ModelFileError(f"{source}: metadata must be a JSON object")
    missing = [k for k in METADATA_KEYS if k not in meta]
    if missing:
        raise ModelFileError(f"{source}: metadata lacks {missing}; is it an eddy-gym model?")
    if meta["format"] != METADATA_FORMAT:
        raise ModelFileError(f"{source}: metadata format {meta['format']!r}, expected {METADATA_FORMAT!r}")
    if meta["action_level"] not in ACTION_LEVELS:
        raise ModelFileError(f"{source}: unknown action level {meta['action_level']!r}; known: {list(ACTION_LEVELS)}")
    allowed = {"force_scale", "residual_scale", "strategy"}
    if not isinstance(meta["level_kwargs"], Mapping) or set(meta["level_kwargs"]) - allowed:
        raise ModelFileError(f"{source}: level_kwargs must be a mapping with keys among {sorted(allowed)}")
    norm = meta["normalization"]
    if not isinstance(norm, Mapping) or (norm.get("obs") and not {"mean", "var"} <= set(norm)):
        raise ModelFileError(f"{source}: normalization must be a mapping, with 'mean' and 'var' when 'obs' is true")
    try:
        EnvSpec.from_dict(meta["env_spec"])
        ObservationOptions(**meta["observation"])
    except (ValueError, TypeError) as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    return dict(meta)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata of a model: ``<name>.json`` beside a ``.zip``, or the ONNX file's own."""
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"model file {str(p)!r} does not exist")
    if p.suffix == ".onnx":
        from agents.onnx_actor import onnx_metadata

        return check_metadata(onnx_metadata(p), str(p))
    meta_path = p.with_suffix(".json")
    if not meta_path.is_file():
        raise ModelFileError(f"{str(p)!r} has no metadata file {meta_path.name!r} beside it")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{str(meta_path)!r} is not valid JSON: {exc}") from None
    return check_metadata(meta, str(meta_path))


class TrainedPolicy:
    """A trained network behind its action level, as an eddy-gym policy.

    :param actor: the network (:class:`Actor`)
    :param metadata: the model's metadata (:data:`METADATA_KEYS`)
    :param trajectory: the trajectory a ``residual`` model with the ``reference`` strategy plans for
    """

    supports_batch = True

    def __init__(self, actor: Actor, metadata: Mapping[str, Any], trajectory: Any = "random") -> None:
        self.metadata = check_metadata(metadata, "model")
        self.actor = actor
        self.spec = EnvSpec.from_dict(self.metadata["env_spec"])
        self.level = ActionLevel(
            self.metadata["action_level"],
            self.metadata["system"],
            self.spec.control_hz,
            ObservationOptions(**self.metadata["observation"]),
            trajectory=trajectory,
            **self.metadata["level_kwargs"],
        )
        own = EnvSpec.from_parts(self.spec.system, self.level.env_layout, self.spec.control_hz)
        diff = self.spec.mismatch(own)
        if diff is not None:
            raise ModelFileError(f"model metadata names {diff}, the system's own layout: the file is inconsistent")
        self.normalizer = ObservationNormalizer.from_dict(self.metadata["normalization"], self.level.observation_size)
        for what, own, described in (
            ("observation", getattr(actor, "observation_size", None), self.level.observation_size),
            ("action", getattr(actor, "action_size", None), self.level.action_size),
        ):
            if own is not None and own != described:
                raise ModelFileError(
                    f"the network has {own} {what} entries, but its metadata describes {described}: "
                    "model and metadata do not belong together"
                )
        self._n_rows = 0
        self._pending = np.zeros(0, dtype=bool)

    @property
    def name(self) -> str:
        return f"{self.metadata['algorithm']}-{self.metadata['action_level']}"

    def reset(self, mask: NDArray[np.bool_] | None = None) -> None:
        """Restart every row (``mask`` None) or the rows in ``mask`` at their next observation."""
        if mask is None:
            self._n_rows = 0
            self._pending = np.zeros(0, dtype=bool)
            self.level.reset()
            return
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape != self._pending.shape:
            raise ValueError(f"reset mask has {m.size} rows; the policy holds {self._n_rows}")
        self._pending |= m

    def predict(
        self,
        observation: NDArray[np.floating],
        state: Any = None,
        episode_start: NDArray[np.bool_] | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Normalised currents (N, n) for env observations (N, D) or (D,)."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        size = self.level.env_layout.size
        if batch.ndim != 2 or batch.shape[1] != size:
            raise ValueError(f"observation must have {size} entries ({self.spec.system}), got shape {obs.shape}")
        if not np.all(np.isfinite(batch)):
            raise ValueError("observation contains NaN or inf")
        n = len(batch)
        starts = (
            np.zeros(n, dtype=bool)
            if episode_start is None
            else np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,)).copy()
        )
        if n != self._n_rows:
            if self._n_rows and not starts.all():
                raise ValueError(f"batch of {n} observations, but the policy holds {self._n_rows} rows: call reset()")
            self._n_rows, self._pending = n, np.ones(n, dtype=bool)
            self.level.reset()
        starts |= self._pending
        self._pending[:] = False
        agent_obs = self.normalizer(self.level.observe(batch, starts))
        action = np.asarray(self.actor(agent_obs, starts), dtype=np.float32).reshape(n, self.level.action_size)
        out = self.level.actions(action)
        return (out[0] if single else out), state

    def position_estimate(self) -> NDArray[np.float64] | None:
        """The baseline EKF's position estimate (N, 3) (m), where the level runs one."""
        return None if self.level.baseline is None else self.level.baseline.position_estimate()


def load_policy(path: str | Path, trajectory: Any = "random") -> TrainedPolicy:
    """A :class:`TrainedPolicy` from a model file: an SB3 ``.zip`` (with its ``.json``) or an ``.onnx``.

    A ``.zip`` holds pickled Python objects: load only files you trust. ONNX is the safe form.
    :raises ModelFileError: missing, corrupt or incomplete file (a one-line message)
    """
    p = Path(path)
    meta = read_metadata(p)
    factory: Callable[[Path, Mapping[str, Any]], Actor]
    if p.suffix == ".onnx":
        from agents.onnx_actor import OnnxActor as factory
    elif p.suffix == ".zip":
        from agents.sb3_actor import Sb3Actor as factory
    else:
        raise ModelFileError(f"model file {str(p)!r}: expected a .zip (Stable-Baselines3) or .onnx file")
    return TrainedPolicy(factory(p, meta), meta, trajectory=trajectory)
