"""Deprecated: ``identify`` moved to :mod:`eddy_cli.commands.identify`; this module stays for one version."""

import warnings
from typing import Any

from eddy_cli.commands.identify import IDENTIFY, LATENCY_CHOICES, cmd_identify
from eddy_cli.common import add_commands

__all__ = ["add_identify_command", "IDENTIFY", "LATENCY_CHOICES", "cmd_identify"]

warnings.warn(
    "eddy_cli.identify_command is deprecated; use eddy_cli.commands.identify", DeprecationWarning, stacklevel=2
)


def add_identify_command(sub: Any) -> None:
    """Add ``identify`` to the ``eddy-gym`` subcommands ``sub``."""
    add_commands(sub, IDENTIFY)
