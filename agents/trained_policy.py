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
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from agents.action_levels import ACTION_LEVELS, ActionLevel, ObservationOptions
from baselines.policies import BatchedPolicy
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
    """The network: normalised agent observations (N, D) -> actions (N, k) in [-1, 1].

    An actor whose ``row_invariant`` attribute is True computes each row from that row alone and
    is given whole batches; any other (non-recurrent) actor is called one row at a time.
    """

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
    allowed = {"force_scale", "residual_scale", "strategy", "observer", "tuning"}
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


class TrainedPolicy(BatchedPolicy):
    """A trained network behind its action level, as an eddy-gym policy.

    The batch bookkeeping (a fixed batch size, rows restarted only when told) is the baselines'
    :class:`~baselines.policies.BatchedPolicy`; here a batch goes through the level, the
    normalisation and the network.

    :param actor: the network (:class:`Actor`)
    :param metadata: the model's metadata (:data:`METADATA_KEYS`)
    :param trajectory: the trajectory a ``residual`` model with the ``reference`` strategy plans for
    """

    def __init__(self, actor: Actor, metadata: Mapping[str, Any], trajectory: Any = "random") -> None:
        meta = check_metadata(metadata, "model")
        described = EnvSpec.from_dict(meta["env_spec"])
        level = ActionLevel(
            meta["action_level"],
            meta["system"],
            described.control_hz,
            ObservationOptions(**meta["observation"]),
            trajectory=trajectory,
            **meta["level_kwargs"],
        )
        super().__init__(level.system, described.control_hz)
        if level.options.privileged:  # its input has the plant's fields: it runs only on an env that gives them
            self.layout = level.env_layout
            self.spec = EnvSpec.from_parts(level.system.name, self.layout, self.control_hz)
        diff = described.mismatch(self.spec)
        if diff is not None:
            raise ModelFileError(f"model metadata names {diff}, the system's own layout: the file is inconsistent")
        self.metadata, self.actor, self.level = meta, actor, level
        self.normalizer = ObservationNormalizer.from_dict(meta["normalization"], level.observation_size)
        for what, own, size in (
            ("observation", getattr(actor, "observation_size", None), level.observation_size),
            ("action", getattr(actor, "action_size", None), level.action_size),
        ):
            if own is not None and own != size:
                raise ModelFileError(
                    f"the network has {own} {what} entries, but its metadata describes {size}: "
                    "model and metadata do not belong together"
                )

    @property
    def name(self) -> str:
        return f"{self.metadata['algorithm']}-{self.metadata['action_level']}"

    def _new_rows(self, n: int) -> None:
        self.level.reset()

    def _act(self, batch: NDArray[np.float64], restart: NDArray[np.bool_]) -> NDArray[np.float32]:
        agent_obs = self.normalizer(self.level.observe(batch, restart))
        if getattr(self.actor, "recurrent", False) or getattr(self.actor, "row_invariant", False):
            action = np.asarray(self.actor(agent_obs, restart), dtype=np.float32)
        else:
            # one row at a time: a network's output must not depend on which other trials share the
            # batch (BLAS picks its kernels by batch size; 1e-8 in an action can move a trial's RMSE)
            action = np.concatenate(
                [np.asarray(self.actor(agent_obs[k : k + 1], restart[k : k + 1]), dtype=np.float32).reshape(1, -1)
                 for k in range(len(batch))]
            )  # fmt: skip
        return self.level.actions(action.reshape(len(batch), -1))

    def position_estimate(self) -> NDArray[np.float64] | None:
        """The baseline EKF's position estimate (N, 3) (m), where the level runs one."""
        return None if self.level.baseline is None else self.level.baseline.position_estimate()


def load_policy(path: str | Path, trajectory: Any = "random") -> TrainedPolicy:
    """A :class:`TrainedPolicy` from a model file: an SB3 ``.zip`` (with its ``.json``) or an ``.onnx``.

    A ``.zip`` holds pickled Python objects: load only files you trust. ONNX is the safe form.
    :raises ModelFileError: missing, corrupt or incomplete file (a one-line message)
    """
    p = Path(path)
    if p.suffix == ".onnx":
        from agents.onnx_actor import OnnxActor

        if not p.is_file():
            raise ModelFileError(f"model file {str(p)!r} does not exist")
        onnx_actor = OnnxActor(p)  # one session: the network and its embedded metadata
        actor: Actor = onnx_actor
        meta = check_metadata(onnx_actor.metadata, str(p))
    elif p.suffix == ".zip":
        from agents.sb3_actor import Sb3Actor

        meta = read_metadata(p)
        actor = Sb3Actor(p, meta)
    else:
        raise ModelFileError(f"model file {str(p)!r}: expected a .zip (Stable-Baselines3) or .onnx file")
    return TrainedPolicy(actor, meta, trajectory=trajectory)
