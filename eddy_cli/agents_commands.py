"""Deprecated: ``train`` and ``export-policy`` moved to :mod:`eddy_cli.commands.agents`; this module stays for one version."""

import warnings
from typing import Any

from eddy_cli.commands.agents import (
    ACTION_CHOICES,
    ALGO_CHOICES,
    ENV_CHOICES,
    EVAL_ALSO_CHOICES,
    EXPORT_POLICY,
    TRAIN,
    cmd_export_policy,
    cmd_train,
)
from eddy_cli.common import add_commands

__all__ = [
    "add_agent_commands",
    "ACTION_CHOICES",
    "ALGO_CHOICES",
    "ENV_CHOICES",
    "EVAL_ALSO_CHOICES",
    "EXPORT_POLICY",
    "TRAIN",
    "cmd_export_policy",
    "cmd_train",
]

warnings.warn("eddy_cli.agents_commands is deprecated; use eddy_cli.commands.agents", DeprecationWarning, stacklevel=2)


def add_agent_commands(sub: Any) -> None:
    """Add ``train`` and ``export-policy`` to the ``eddy-gym`` subcommands ``sub``."""
    add_commands(sub, TRAIN, EXPORT_POLICY)
