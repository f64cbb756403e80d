"""The fixed-order MLP actor against torch, its batch invariance, and what it refuses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.mlp_actor import FixedOrderMlp, UnsupportedNetwork  # noqa: E402
from agents.sb3_actor import Sb3Actor  # noqa: E402
from agents.trained_policy import read_metadata  # noqa: E402

MODELS = sorted((Path(__file__).resolve().parents[1] / "agents" / "models").glob("ppo-*-5coil-s*.zip"))


def _obs(n: int, size: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(scale=2.0, size=(n, size)).astype(np.float32)


@pytest.mark.parametrize("path", MODELS[:: max(1, len(MODELS) // 3)], ids=lambda p: p.stem)
def test_shipped_actor_matches_torch(path: Path) -> None:
    actor = Sb3Actor(path, read_metadata(path))
    assert actor.fixed_order is not None and actor.row_invariant
    obs = _obs(64, actor.observation_size)
    torch_action, _ = actor.model.predict(obs, deterministic=True)
    ours = actor(obs, np.zeros(len(obs), dtype=bool))
    assert ours.dtype == np.float32 and ours.shape == torch_action.shape
    np.testing.assert_allclose(ours, torch_action, rtol=0, atol=2e-6)  # float32 rounding of 64-wide sums


def test_a_row_is_the_same_alone_and_in_any_batch() -> None:
    path = MODELS[0]
    actor = Sb3Actor(path, read_metadata(path))
    obs = _obs(256, actor.observation_size, seed=1)
    whole = actor(obs, np.zeros(256, dtype=bool))
    for k in (0, 7, 255):
        np.testing.assert_array_equal(actor(obs[k : k + 1], np.zeros(1, dtype=bool))[0], whole[k])
    np.testing.assert_array_equal(actor(obs[3:13], np.zeros(10, dtype=bool)), whole[3:13])


def test_layers_and_clip_as_documented() -> None:
    w1 = np.array([[1.0, -2.0], [0.5, 0.25]], dtype=np.float32)
    b1 = np.array([0.1, -0.1], dtype=np.float32)
    w2 = np.array([[2.0, 1.0]], dtype=np.float32)
    mlp = FixedOrderMlp([(w1, b1, "ReLU"), (w2, np.zeros(1, np.float32), "Identity")], [-1.0], [1.0])
    x = np.array([[0.3, 0.1], [-1.0, 2.0]], dtype=np.float32)
    h = np.maximum(x.astype(np.float64) @ w1.T.astype(np.float64) + b1, 0.0)
    expected = np.clip(h @ w2.T.astype(np.float64), -1.0, 1.0).astype(np.float32)
    np.testing.assert_allclose(mlp(x), expected, rtol=1e-7)
    tanh = FixedOrderMlp([(w1, b1, "Tanh")], [-5.0, -5.0], [5.0, 5.0])
    np.testing.assert_allclose(tanh(x), np.tanh(x.astype(np.float64) @ w1.T + b1), rtol=1e-6)


def test_unsupported_networks_are_refused() -> None:
    w = np.ones((2, 2))
    with pytest.raises(UnsupportedNetwork, match="Sigmoid"):
        FixedOrderMlp([(w, np.zeros(2), "Sigmoid")], [-1, -1], [1, 1])
    with pytest.raises(UnsupportedNetwork, match="chain"):
        FixedOrderMlp([(w, np.zeros(2), "Tanh"), (np.ones((1, 3)), np.zeros(1), "Identity")], [-1], [1])
