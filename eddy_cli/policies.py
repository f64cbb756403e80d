"""The policy resolver: ``"pid-sqp"``, ``"open-loop"``, ``"open-loop-online"`` or a trained model path (.zip, .onnx) -> a policy object.

A ``.zip`` model holds pickled Python objects: load only files you trust; ``.onnx`` is the safe form."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from baselines import OBSERVERS, STARTS, STRATEGIES, TUNING_NAMES, OpenLoopPolicy, PidSqpPolicy
from eddy_cli.common import POLICY_NAMES
from eddy_gym.tasks.trajectories import hold

__all__ = ["resolve_policy", "start_currents", "POLICY_NAMES"]


def resolve_policy(
    name: str,
    system: Any,
    strategy: str = "min-delta",
    trajectory: str = "cube",
    observer: str = "paper",
    start: str = "island",
    tuning: str = "paper",
) -> Any:
    """A policy with ``predict()`` for a name or a model file.

    :param observer: the pid-sqp policy's observer (``paper`` or ``force-scale``)
    :param start: the pid-sqp policy's currents at an episode start (``island`` or ``zero``)
    :param tuning: the pid-sqp policy's loop tuning (``paper`` or ``tuned``: :mod:`baselines.tuning`)
    :raises ValueError: unknown name, strategy, observer, start or tuning, either for another policy,
        a missing or unsupported model file
    """
    if observer not in OBSERVERS:
        raise ValueError(f"unknown observer {observer!r}; choose one of {list(OBSERVERS)}")
    if start not in STARTS:
        raise ValueError(f"unknown start {start!r}; choose one of {list(STARTS)}")
    if tuning not in TUNING_NAMES:
        raise ValueError(f"unknown tuning {tuning!r}; choose one of {list(TUNING_NAMES)}")
    if name == "pid-sqp":
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; choose one of {list(STRATEGIES)}")
        return PidSqpPolicy(
            system, strategy=strategy, trajectory=trajectory, observer=observer, start=start, tuning=tuning
        )
    if observer != "paper":
        raise ValueError(f"--observer {observer} applies to the pid-sqp policy only, not to {name!r}")
    if start != "island":
        raise ValueError(f"--start {start} applies to the pid-sqp policy only, not to {name!r}")
    if tuning != "paper":
        raise ValueError(f"--tuning {tuning} applies to the pid-sqp policy only, not to {name!r}")
    if name == "open-loop":
        return OpenLoopPolicy(system, trajectory=trajectory)
    if name == "open-loop-online":
        return OpenLoopPolicy(system, trajectory=trajectory, replan="online")
    path = Path(name)
    if path.suffix not in (".zip", ".onnx"):
        if not path.exists():
            raise ValueError(
                f"unknown policy {name!r}: use one of {list(POLICY_NAMES)} or the path of a trained model (.zip, .onnx)"
            )
        raise ValueError(f"policy file {name!r} is neither a Stable-Baselines3 model (.zip) nor an ONNX file (.onnx)")
    if not path.exists():
        raise ValueError(f"model file {name!r} does not exist")
    from agents.trained_policy import load_policy  # numpy only; the .zip path imports SB3 and torch itself

    try:
        policy = load_policy(path, trajectory=trajectory)  # bound to the env by its spec (check_spec) before any step
    except ImportError as exc:
        raise ValueError(f"cannot load {name!r}: trained models need the 'rl' extra ({exc})") from None
    if path.suffix == ".zip":
        import torch

        torch.set_num_threads(1)  # this process only runs small networks: one thread is the fastest
    return policy


def start_currents(system: Any, start: Any) -> np.ndarray:
    """The open-loop stable currents (A) that hold the nominal sample at ``start`` (m): what the
    hardware bridge applies until the sample is detected steadily (our choice; the paper does not
    say how its rig holds the sample before a trial)."""
    plan = OpenLoopPolicy(system, trajectory=hold(system.workspace, np.asarray(start, dtype=float))).plan
    assert plan is not None  # replan="plan": planned at construction
    return plan.at(0.0)
