"""Checks of an algorithm's numeric hyperparameters before any work, with one-line errors.

SB3 checks some values with ``assert`` (``learning_rate=nan`` from ``--set`` arrives as the string
``"nan"`` and ends in an ``AssertionError`` traceback) and others not at all (a negative ``gamma``
trains). :func:`check_hyperparameters` refuses what cannot be meant, naming the key, the value and
what is allowed; what it does not know it leaves to the algorithm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["NUMERIC_HYPERPARAMETERS", "Range", "check_hyperparameters"]


@dataclass(frozen=True)
class Range:
    """What a numeric hyperparameter may be: ``low`` (exclusive unless ``closed_low``) to ``high`` (inclusive).

    :param integer: whole numbers only
    :param schedule: the zoo's ``lin_<value>`` (a linear decay from ``value``) is allowed too
    :param words: strings the algorithm takes as they are (SAC's ``ent_coef: auto``)
    """

    low: float
    high: float = math.inf
    closed_low: bool = False
    integer: bool = False
    schedule: bool = False
    words: tuple[str, ...] = ()

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        low = f">= {self.low:g}" if self.closed_low else f"> {self.low:g}"
        bound = low if math.isinf(self.high) else f"in {'[' if self.closed_low else '('}{self.low:g}, {self.high:g}]"
        extra = ["'lin_<value>' (a linear decay)"] if self.schedule else []
        extra += [repr(w) for w in self.words]
        return f"{kind} {bound}" + (f", or {' or '.join(extra)}" if extra else "")

    def admits(self, value: Any) -> bool:
        if isinstance(value, str):
            if value in self.words or any(value.startswith(f"{w}_") for w in self.words):
                return True
            if self.schedule and value.startswith("lin_"):
                return self.admits(_number(value[4:]))
            return False
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return False
        if self.integer and float(value) != int(value):
            return False
        above = value >= self.low if self.closed_low else value > self.low
        return above and value <= self.high


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


NUMERIC_HYPERPARAMETERS: dict[str, Range] = {
    "learning_rate": Range(0.0, schedule=True),
    "gamma": Range(0.0, 1.0),
    "gae_lambda": Range(0.0, 1.0, closed_low=True),
    "clip_range": Range(0.0, schedule=True),
    "ent_coef": Range(0.0, closed_low=True, words=("auto",)),
    "vf_coef": Range(0.0, closed_low=True),
    "max_grad_norm": Range(0.0),
    "tau": Range(0.0, 1.0),
    "target_kl": Range(0.0),
    "n_steps": Range(1.0, closed_low=True, integer=True),
    "batch_size": Range(1.0, closed_low=True, integer=True),
    "n_epochs": Range(1.0, closed_low=True, integer=True),
    "buffer_size": Range(1.0, closed_low=True, integer=True),
    "learning_starts": Range(0.0, closed_low=True, integer=True),
    "policy_delay": Range(1.0, closed_low=True, integer=True),
    "target_policy_noise": Range(0.0, closed_low=True),
    "target_noise_clip": Range(0.0, closed_low=True),
}
"""The hyperparameters checked, by name (SB3's and sb3-contrib's keyword arguments)."""

_POLICY_NUMBERS = {"log_std_init": Range(-math.inf)}


def check_hyperparameters(hyperparams: Mapping[str, Any]) -> None:
    """Refuse a known numeric hyperparameter outside its range (``ValueError``, one line).

    ``None`` passes where SB3 takes it (``target_kl``, ``clip_range_vf`` are not checked).
    """
    for key, allowed in NUMERIC_HYPERPARAMETERS.items():
        if key in hyperparams and not (key == "target_kl" and hyperparams[key] is None):
            _check(key, hyperparams[key], allowed)
    policy_kwargs = hyperparams.get("policy_kwargs")
    if isinstance(policy_kwargs, Mapping):
        for key, allowed in _POLICY_NUMBERS.items():
            if key in policy_kwargs:
                _check(f"policy_kwargs.{key}", policy_kwargs[key], allowed)


def _check(key: str, value: Any, allowed: Range) -> None:
    if not allowed.admits(value):
        raise ValueError(f"hyperparameter {key}={value!r}: must be {allowed.describe()}")
