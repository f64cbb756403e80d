"""The policy resolver: ``"pid-sqp"``, ``"open-loop"`` or a trained model path -> a policy object."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from baselines import STRATEGIES, OpenLoopPolicy, PidSqpPolicy

__all__ = ["resolve_policy", "POLICY_NAMES"]

POLICY_NAMES = ("pid-sqp", "open-loop")


def resolve_policy(name: str, system: Any, strategy: str = "min-delta", trajectory: str = "cube") -> Any:
    """A policy with ``predict()`` for a name or a model file.

    :raises ValueError: unknown name, unknown strategy, missing or unsupported model file
    """
    if name == "pid-sqp":
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; choose one of {list(STRATEGIES)}")
        return PidSqpPolicy(system, strategy=strategy, trajectory=trajectory)
    if name == "open-loop":
        return OpenLoopPolicy(system, trajectory=trajectory)
    path = Path(name)
    if not path.exists():
        raise ValueError(
            f"unknown policy {name!r}: use one of {list(POLICY_NAMES)} or the path of a trained model (.zip)"
        )
    if path.suffix != ".zip":
        raise ValueError(f"policy file {name!r} is not a Stable-Baselines3 model (.zip)")
    try:
        from agents import load_policy  # type: ignore[attr-defined]
    except ImportError:
        raise ValueError(
            f"cannot load {name!r}: trained-model policies need the 'rl' extra and agents.load_policy"
        ) from None
    return load_policy(path)
