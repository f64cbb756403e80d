"""Policy specs of ``eddy-gym benchmark --policy``: what evaluate's ``--policy`` takes, optionally
followed by evaluate's policy flags after a colon, ``pid-sqp:observer=force-scale,strategy=min-power,start=zero``.

Each spec has a canonical text (the name, then the options that differ from evaluate's defaults,
sorted by key) and a slug: the folder name of its cells, unique, readable and safe in a path
(``pid-sqp``, ``pid-sqp_observer-force-scale_strategy-min-power``, ``ppo-residual-5coil-s0``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import PurePath

from eddy_cli.common import OBSERVER_CHOICES, POLICY_NAMES, START_CHOICES, STRATEGY_CHOICES, TUNING_CHOICES
from eddy_cli.evaluation_run import PolicyChoice

__all__ = ["PolicySpec", "parse_policy_spec", "POLICY_OPTIONS"]

_CHOICES = {
    "strategy": STRATEGY_CHOICES,
    "observer": OBSERVER_CHOICES,
    "start": START_CHOICES,
    "tuning": TUNING_CHOICES,
}

POLICY_OPTIONS = ("strategy", "observer", "start", "tuning")
"""The keys a spec may set: evaluate's ``--strategy``, ``--observer``, ``--start`` and ``--tuning`` (pid-sqp only)."""
_DEFAULTS = {
    "strategy": PolicyChoice.strategy,
    "observer": PolicyChoice.observer,
    "start": PolicyChoice.start,
    "tuning": PolicyChoice.tuning,
}
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class PolicySpec:
    """One ``--policy`` of a benchmark."""

    text: str
    """As given on the command line."""
    choice: PolicyChoice
    """What it asks evaluate to run."""

    @property
    def canonical(self) -> str:
        """The name and its non-default options, sorted: equal for two specs that run the same policy."""
        c = self.choice
        opts = [f"{k}={getattr(c, k)}" for k in sorted(POLICY_OPTIONS) if getattr(c, k) != _DEFAULTS[k]]
        return c.name + (":" + ",".join(opts) if opts else "")

    @property
    def slug(self) -> str:
        """The cells' folder name: the policy (a model file's stem) and its non-default options, ``_key-value``."""
        c = self.choice
        base = c.name if c.name in POLICY_NAMES else PurePath(c.name).stem
        parts = [base] + [f"{k}-{getattr(c, k)}" for k in sorted(POLICY_OPTIONS) if getattr(c, k) != _DEFAULTS[k]]
        slug = _UNSAFE.sub("-", "_".join(parts)).strip(".-") or "policy"
        return slug


def _is_policy_name(name: str) -> bool:
    return name in POLICY_NAMES or PurePath(name).suffix in (".zip", ".onnx")


def parse_policy_spec(text: str) -> PolicySpec:
    """Parse ``NAME[:KEY=VALUE,...]`` (keys: strategy, observer, start, tuning; pid-sqp only).

    The name is not resolved here (see :func:`eddy_cli.evaluation_run.resolve_checked`). A colon
    followed by no ``=``, after something that is not a policy name, is part of the name (a path).

    :raises ValueError: an empty name, an option that is not KEY=VALUE, an unknown or repeated
        key, a value evaluate does not take, or an option for a policy other than pid-sqp
    """
    name, sep, rest = text.rpartition(":")
    if not sep or ("=" not in rest and not _is_policy_name(name)):
        name, sep, rest = text, "", ""  # a colon inside a path
    if sep and not rest.strip():
        raise ValueError(f"--policy {text!r}: expected KEY=VALUE options after ':'")
    name = name.strip()
    if not name:
        raise ValueError(f"--policy {text!r}: no policy name before the options")
    choices = _CHOICES
    given: dict[str, str] = {}
    for item in rest.split(",") if sep else []:
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key or not value:
            raise ValueError(f"--policy {text!r}: expected KEY=VALUE options after ':', got {item!r}")
        if key not in choices:
            raise ValueError(f"--policy {text!r}: unknown option {key!r}; choose from {', '.join(POLICY_OPTIONS)}")
        if key in given:
            raise ValueError(f"--policy {text!r}: option {key!r} given twice")
        if value not in choices[key]:
            raise ValueError(f"--policy {text!r}: unknown {key} {value!r}; choose from {', '.join(choices[key])}")
        given[key] = value
    if given and name != "pid-sqp":
        raise ValueError(f"--policy {text!r}: {', '.join(given)} applies to the pid-sqp policy only")
    return PolicySpec(text, PolicyChoice(name, **given))
