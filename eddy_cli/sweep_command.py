"""Deprecated: ``sweep`` moved to :mod:`eddy_cli.commands.agents`; this module stays for one version."""

import warnings
from typing import Any

from eddy_cli.commands.agents import SWEEP, cmd_sweep
from eddy_cli.common import add_commands

__all__ = ["add_sweep_command", "SWEEP", "cmd_sweep"]

warnings.warn("eddy_cli.sweep_command is deprecated; use eddy_cli.commands.agents", DeprecationWarning, stacklevel=2)


def add_sweep_command(sub: Any) -> None:
    """Add ``sweep`` to the ``eddy-gym`` subcommands ``sub``."""
    add_commands(sub, SWEEP)
