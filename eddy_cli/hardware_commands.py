"""Deprecated: ``rollout``, ``emulate`` and ``calibrate-camera`` moved to :mod:`eddy_cli.commands.hardware`; this module stays for one version."""

import warnings
from typing import Any

from eddy_cli.commands.hardware import (
    CALIBRATE_CAMERA,
    EMULATE,
    EXIT_FAULT,
    ROLLOUT,
    cmd_calibrate_camera,
    cmd_emulate,
    cmd_rollout,
)
from eddy_cli.common import add_commands

__all__ = [
    "add_hardware_commands",
    "CALIBRATE_CAMERA",
    "EMULATE",
    "EXIT_FAULT",
    "ROLLOUT",
    "cmd_calibrate_camera",
    "cmd_emulate",
    "cmd_rollout",
]

warnings.warn(
    "eddy_cli.hardware_commands is deprecated; use eddy_cli.commands.hardware", DeprecationWarning, stacklevel=2
)


def add_hardware_commands(sub: Any) -> None:
    """Add ``rollout``, ``emulate`` and ``calibrate-camera`` to the ``eddy-gym`` subcommands ``sub``."""
    add_commands(sub, ROLLOUT, EMULATE, CALIBRATE_CAMERA)
