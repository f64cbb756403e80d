"""The SB3 model of a training run, from its configuration's hyperparameters."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agents.config import TrainConfig

__all__ = ["build_model", "schedule"]


def schedule(value: Any) -> Any:
    """The zoo's ``lin_<x>`` linear schedule, or the value."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: progress * start
    return value


def build_model(algo_cls: type, cfg: TrainConfig, env: Any, seed: int, action_size: int, tensorboard: Path) -> Any:
    """The untrained model of ``cfg`` on the training env (CPU; TensorBoard logs under ``tensorboard``).

    ``action_size`` sizes the exploration noise of the zoo's ``noise_type``/``noise_std``. An unknown
    hyperparameter is a one-line ``ValueError`` (the env is closed).
    """
    hyper = {k: schedule(v) for k, v in cfg.hyperparams.items()}
    if isinstance(hyper.get("action_noise"), dict):
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        spec_noise = hyper.pop("action_noise")
        noise_cls = NormalActionNoise if spec_noise["type"] == "normal" else OrnsteinUhlenbeckActionNoise
        hyper["action_noise"] = noise_cls(np.zeros(action_size), spec_noise["std"] * np.ones(action_size))
    try:
        return algo_cls(
            cfg.policy, env, seed=int(seed), device="cpu", verbose=0, tensorboard_log=str(tensorboard), **hyper
        )
    except TypeError as exc:  # an unknown or misspelt hyperparameter
        env.close()
        raise ValueError(f"{cfg.algo} does not take these hyperparameters: {exc}") from None
    except (AssertionError, ValueError) as exc:  # SB3's own checks (asserts) of a value ours let through
        env.close()
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        given = ", ".join(f"{k}={v!r}" for k, v in sorted(cfg.hyperparams.items()) if not isinstance(v, dict))
        raise ValueError(f"{cfg.algo} refused the hyperparameters ({given}): {first}") from None
