"""A Stable-Baselines3 MLP policy's deterministic action, computed in a fixed order of operations.

torch runs a network through BLAS-like kernels whose choice (and so the last bits of every sum)
depends on the batch size, the thread count and the CPU; a closed-loop trial turns a 1e-8
difference in an action into a different trial.  :class:`FixedOrderMlp` copies the weights of an
actor-critic MLP (``ActorCriticPolicy`` with a flat observation: PPO, A2C) once and evaluates the
actor's mean action row by row in a compiled loop that sums in index order, in float64 from the
float32 weights, so a row's action depends on that row's observation alone.  It agrees with torch
to float32 rounding (``tests/test_mlp_actor.py``) and is several times faster than torch for one
row.  Networks it cannot copy (other layers, recurrent or squashed policies) are refused with
:class:`UnsupportedNetwork`; the caller then runs torch.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["FixedOrderMlp", "UnsupportedNetwork", "ACTIVATIONS"]

ACTIVATIONS = {"Identity": 0, "Tanh": 1, "ReLU": 2}
"""torch activation class name -> the kernel's code."""


class UnsupportedNetwork(ValueError):
    """A policy whose network :class:`FixedOrderMlp` cannot copy."""


@njit(cache=True)
def _forward(obs, weights, layers, out):  # pragma: no cover - compiled
    """``out`` (N, k) float32 from ``obs`` (N, D): per row, layer by layer, ``act(W x + b)``.

    :param weights: every layer's W (row-major) then b, concatenated (float64)
    :param layers: (L, 5) int64 rows ``n_in, n_out, offset of W, offset of b, activation``
    """
    width = 0
    for li in range(layers.shape[0]):
        width = max(width, layers[li, 0], layers[li, 1])
    x = np.empty(width)
    y = np.empty(width)
    for e in range(obs.shape[0]):
        n0 = layers[0, 0]
        for j in range(n0):
            x[j] = float(obs[e, j])
        for li in range(layers.shape[0]):
            n_in, n_out, ow, ob, act = layers[li, 0], layers[li, 1], layers[li, 2], layers[li, 3], layers[li, 4]
            for i in range(n_out):
                acc = weights[ob + i]
                base = ow + i * n_in
                for j in range(n_in):
                    acc += weights[base + j] * x[j]
                if act == 1:
                    acc = math.tanh(acc)
                elif act == 2:
                    acc = max(acc, 0.0)
                y[i] = acc
            for i in range(n_out):
                x[i] = y[i]
        for i in range(out.shape[1]):
            out[e, i] = np.float32(x[i])


class FixedOrderMlp:
    """The actor of an SB3 ``ActorCriticPolicy`` (flat observation, MLP extractor, Gaussian action):
    ``clip(action_net(policy_net(obs)), low, high)``, as SB3's ``predict(deterministic=True)``.

    :param linears: [(W (out, in), b (out,), activation name)] from input to action
    :param low, high: the action space's bounds
    """

    def __init__(
        self, linears: list[tuple[NDArray[Any], NDArray[Any], str]], low: NDArray[Any], high: NDArray[Any]
    ) -> None:
        rows: list[tuple[int, int, int, int, int]] = []
        chunks: list[NDArray[np.float64]] = []
        offset = 0
        for w, b, act in linears:
            w64, b64 = np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)
            if act not in ACTIVATIONS:
                raise UnsupportedNetwork(f"activation {act!r} is not one of {sorted(ACTIVATIONS)}")
            n_out, n_in = w64.shape
            if b64.shape != (n_out,) or (rows and rows[-1][1] != n_in):
                raise UnsupportedNetwork(f"layer {len(rows)}: weights {w64.shape} and bias {b64.shape} do not chain")
            rows.append((n_in, n_out, offset, offset + w64.size, ACTIVATIONS[act]))
            chunks += [w64.ravel(), b64]
            offset += w64.size + b64.size
        if not rows:
            raise UnsupportedNetwork("the network has no layers")
        self.layers = np.array(rows, dtype=np.int64)
        self.weights = np.ascontiguousarray(np.concatenate(chunks))
        self.low = np.asarray(low, dtype=np.float32)
        self.high = np.asarray(high, dtype=np.float32)
        self.observation_size = int(rows[0][0])
        self.action_size = int(rows[-1][1])
        if self.low.shape != (self.action_size,) or self.high.shape != (self.action_size,):
            raise UnsupportedNetwork(f"action bounds of shape {self.low.shape} for {self.action_size} actions")

    @classmethod
    def from_policy(cls, policy: Any, action_space: Any) -> FixedOrderMlp:
        """A copy of an SB3 policy's actor; :class:`UnsupportedNetwork` if it is not a plain MLP."""
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.policies import ActorCriticPolicy
        from stable_baselines3.common.torch_layers import FlattenExtractor
        from torch import nn

        if type(policy) is not ActorCriticPolicy:  # recurrent and other subclasses keep their own forward
            raise UnsupportedNetwork(f"{type(policy).__name__} is not a plain ActorCriticPolicy")
        if not isinstance(policy.pi_features_extractor, FlattenExtractor) or policy.squash_output:
            raise UnsupportedNetwork("only flat observations and unsquashed actions are copied")
        if not isinstance(policy.action_dist, DiagGaussianDistribution):
            raise UnsupportedNetwork(f"{type(policy.action_dist).__name__} actions are not copied")
        if len(getattr(action_space, "shape", ())) != 1:
            raise UnsupportedNetwork("only a flat Box action space is copied")
        modules = list(policy.mlp_extractor.policy_net) + [policy.action_net]
        linears: list[tuple[NDArray[Any], NDArray[Any], str]] = []
        for m in modules:
            if isinstance(m, nn.Linear):
                bias = m.bias if m.bias is not None else None
                w = m.weight.detach().cpu().numpy()
                linears.append((w, np.zeros(w.shape[0]) if bias is None else bias.detach().cpu().numpy(), "Identity"))
            elif linears and linears[-1][2] == "Identity" and type(m).__name__ in ACTIVATIONS:
                w, b, _ = linears[-1]
                linears[-1] = (w, b, type(m).__name__)
            else:
                raise UnsupportedNetwork(f"layer {type(m).__name__} is not copied")
        return cls(linears, action_space.low, action_space.high)

    def __call__(self, obs: NDArray[np.floating]) -> NDArray[np.float32]:
        """Actions (N, k) of observations (N, D) (already normalised as the model was trained)."""
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, self.observation_size)
        out = np.empty((len(x), self.action_size), dtype=np.float32)
        _forward(x, self.weights, self.layers, out)
        return np.clip(out, self.low, self.high)
