"""``eddy-gym export-policy``: an SB3 ``.zip`` model as an ONNX file that runs without torch.

The exported graph takes the agent's raw observation (``obs``, float32 (N, D)), applies the
training's observation normalisation, runs the network deterministically and clips to [-1, 1]
(``action``, (N, k)): what :class:`agents.trained_policy.TrainedPolicy` does around the zip
model. The model's metadata is embedded (its ``normalization`` marked as folded in), so the
ONNX file alone is a complete policy: ``--policy MODEL.onnx``. Recurrent models are not exported.
"""

from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from agents.onnx_actor import METADATA_KEY
from agents.trained_policy import ModelFileError, ObservationNormalizer, read_metadata

__all__ = ["export_policy"]


def export_policy(model_path: str | Path, out: str | Path, opset: int = 17) -> dict[str, Any]:
    """Write ``out`` (ONNX) from ``model_path`` (a ``.zip`` with its ``.json``); returns the embedded metadata."""
    import onnx
    import torch

    from agents.sb3_actor import Sb3Actor

    src = Path(model_path)
    if src.suffix != ".zip":
        raise ModelFileError(f"export-policy takes a Stable-Baselines3 .zip model, got {str(src)!r}")
    meta = read_metadata(src)
    if meta["algorithm"] == "recurrent-ppo":
        raise ModelFileError("recurrent models are not exported to ONNX (their LSTM state is not in the graph)")
    actor = Sb3Actor(src, meta)
    size = actor.observation_size
    norm = ObservationNormalizer.from_dict(meta["normalization"], size)
    policy = actor.model.policy.to("cpu").eval()

    class Exported(torch.nn.Module):
        mean: torch.Tensor  # the buffers registered in __init__
        scale: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.policy = policy
            mean = norm.mean if norm.mean is not None else np.zeros(size)
            scale = np.sqrt(norm.var + norm.epsilon) if norm.var is not None else np.ones(size)
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))
            self.clip = float(norm.clip) if norm.mean is not None else float("inf")

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            x = torch.clamp((obs - self.mean) / self.scale, -self.clip, self.clip)
            return torch.clamp(self.policy._predict(x, deterministic=True), -1.0, 1.0)

    embedded = copy.deepcopy(meta)
    embedded["normalization"] = {"obs": False, "folded_into_graph": meta["normalization"].get("obs", False)}
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter is deprecated but needs no onnxscript
        torch.onnx.export(
            Exported(), (torch.zeros(1, size),), str(target), dynamo=False, input_names=["obs"],
            output_names=["action"], dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}}, opset_version=opset,
        )  # fmt: skip
    graph = onnx.load(str(target))
    entry = graph.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(embedded)
    onnx.save(graph, str(target))
    return embedded
