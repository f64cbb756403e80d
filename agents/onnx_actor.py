"""An exported ONNX model as an :class:`agents.trained_policy.Actor`, through onnxruntime (no torch).

The file holds the network with its observation normalisation folded in (input ``obs``, the
agent's raw observation; output ``action`` in [-1, 1]) and the model's metadata as the custom
metadata entry :data:`METADATA_KEY` (JSON).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["OnnxActor", "onnx_metadata", "METADATA_KEY"]

METADATA_KEY = "eddy_gym"


def _session(path: Path) -> Any:
    from agents.trained_policy import ModelFileError

    try:
        import onnxruntime
    except ImportError:
        raise ModelFileError("ONNX models need onnxruntime: pip install 'eddy-gym[rl]' (or [hardware])") from None
    try:
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # small networks: one thread is the fastest
        options.inter_op_num_threads = 1
        return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"cannot read {str(path)!r} as an ONNX model: {first}") from None


def onnx_metadata(path: Path) -> dict[str, Any]:
    """The eddy-gym metadata embedded in an ONNX file."""
    return _embedded_metadata(_session(path), path)


def _embedded_metadata(session: Any, path: Path) -> dict[str, Any]:
    from agents.trained_policy import ModelFileError

    props = session.get_modelmeta().custom_metadata_map
    if METADATA_KEY not in props:
        raise ModelFileError(f"{str(path)!r} carries no eddy-gym metadata: export it with eddy-gym export-policy")
    try:
        return json.loads(props[METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{str(path)!r}: its eddy-gym metadata is not valid JSON: {exc}") from None


class OnnxActor:
    """Runs the ONNX network on a batch of agent observations (already raw: it normalises itself)."""

    def __init__(self, path: Path) -> None:
        self.session = _session(path)
        self.metadata = _embedded_metadata(self.session, path)
        """The eddy-gym metadata the file carries (unchecked: see :func:`agents.trained_policy.check_metadata`)."""
        inp = self.session.get_inputs()[0]
        self._input = inp.name
        self.observation_size = int(inp.shape[-1])
        out = self.session.get_outputs()[0].shape[-1]
        self.action_size = int(out) if isinstance(out, int) else None

    def __call__(self, obs: NDArray[np.float32], starts: NDArray[np.bool_]) -> NDArray[np.float32]:
        (action,) = self.session.run(None, {self._input: np.ascontiguousarray(obs, dtype=np.float32)})
        return np.asarray(action, dtype=np.float32)
