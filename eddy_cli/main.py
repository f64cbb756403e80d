"""``eddy-gym``: command-line entry point.

Millimetres at this edge (positions given and printed in mm), SI inside.
Bad input exits with status 2 and a one-line message, never a traceback; Ctrl-C exits
130 with one line; a closed pipe (``eddy-gym info | head -1``) exits 141 quietly.
``eddy-gym --debug ...`` re-raises instead, and an error that is not a user error
(a bug) keeps its traceback.

The commands live in :mod:`eddy_cli.commands`, one module per group; this module only
assembles their parsers (in :data:`COMMANDS` order) and runs the chosen one.
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any, cast

import eddy_gym
from eddy_cli import common
from eddy_cli.commands import agents, driver_check, evaluate, hardware, identify, physics, replay
from eddy_cli.common import (
    EXIT_BROKEN_PIPE,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    CliError,
    Command,
    Parser,
    describe_os_error,
    terminal_safe,
)

__all__ = ["main", "build_parser", "command_parsers", "COMMANDS", "CliError"]

COMMANDS: tuple[Command, ...] = (
    physics.INFO,
    physics.FIELD,
    evaluate.EVALUATE,
    evaluate.REPRODUCE,
    physics.ISLANDS,
    physics.EXPORT,
    agents.TRAIN,
    agents.EXPORT_POLICY,
    hardware.ROLLOUT,
    hardware.EMULATE,
    hardware.CALIBRATE_CAMERA,
    driver_check.DRIVER_CHECK,
    replay.REPLAY,
    identify.IDENTIFY,
    agents.SWEEP,
    evaluate.BENCHMARK,
)
"""Every subcommand, in the order ``eddy-gym --help`` lists them."""


class _Subcommands(argparse._SubParsersAction):
    """The subcommands, each of whose flags are declared only once that command is chosen (or its
    parser asked for): ``eddy-gym --help`` and every other command import nothing of its library."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._undeclared: dict[str, Callable[[argparse.ArgumentParser], None]] = {}

    def add_command(self, command: Command) -> None:
        """Add ``command``'s parser; its flags wait for :meth:`parser_of`."""
        self.add_parser(command.name, help=command.help, description=command.description)
        self._undeclared[command.name] = command.flags

    def parser_of(self, name: str) -> argparse.ArgumentParser:
        """The parser of command ``name``, its flags declared."""
        declare = self._undeclared.pop(name, None)
        if declare is not None:
            declare(self.choices[name])
        return self.choices[name]

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option_string: str | None = None) -> None:  # fmt: skip
        if values and values[0] in self._undeclared:
            self.parser_of(values[0])
        super().__call__(parser, namespace, values, option_string)


def _assemble() -> tuple[argparse.ArgumentParser, _Subcommands]:
    parser = Parser(
        prog="eddy-gym",
        description="eddy-gym: the eddy-current manipulation testbed (positions in mm at this interface, SI inside)",
    )
    parser.add_argument("--version", action="version", version=f"eddy-gym {eddy_gym.__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the full traceback of any error instead of one line (before the command)",
    )
    sub = cast(_Subcommands, parser.add_subparsers(dest="command", required=True, action=_Subcommands))
    for command in COMMANDS:
        sub.add_command(command)
    return parser, sub


def build_parser() -> argparse.ArgumentParser:
    """The ``eddy-gym`` parser (a command's flags are declared when it is parsed)."""
    return _assemble()[0]


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser by name, its flags declared (this imports every command's library)."""
    _, sub = _assemble()
    return {command.name: sub.parser_of(command.name) for command in COMMANDS}


def unrecognized(unknown: Sequence[str], command: argparse.ArgumentParser) -> str:
    """The error for arguments ``command`` does not take, with the closest flag it has where one is close."""
    first = unknown[0]
    flag = first.split("=", 1)[0]
    what = "argument" if len(unknown) == 1 else "arguments"
    message = f"unrecognized {what}: {' '.join(unknown)}"
    if flag.startswith("-"):
        flags = [o for action in command._actions for o in action.option_strings if o.startswith("--")]
        close = difflib.get_close_matches(flag, flags, n=1, cutoff=0.6)
        if close:
            message += f"; did you mean {close[0]}?"
    return message


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at devnull so the flush at exit cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured): nothing left to flush
        pass


def _run(args: argparse.Namespace) -> int:
    """Run the command and flush stdout, so a broken pipe surfaces here rather than at exit."""
    run: Callable[[argparse.Namespace], int] = args.run
    code = run(args)
    sys.stdout.flush()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """The ``eddy-gym`` command; returns the exit status.

    0: done; 2: bad input (one line on stderr); 130: interrupted (Ctrl-C); 141: stdout closed
    by its reader. ``--debug`` re-raises every error instead. Exceptions that are not user
    errors (bugs) propagate with their traceback.
    """
    parser, sub = _assemble()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        command = sub.parser_of(args.command)
        command.error(unrecognized(unknown, command))
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as typed, for run records
    prefix = f"eddy-gym {args.command}"
    try:
        return _run(args)
    except BrokenPipeError:
        if args.debug:
            raise
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prefix}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (CliError, OSError) as exc:
        if args.debug:
            raise
        message = describe_os_error(exc) if isinstance(exc, OSError) else str(exc)
        print(f"{prefix}: error: {terminal_safe(message)}", file=sys.stderr)
        return EXIT_USAGE


_MOVED = {
    "STRATEGY_CHOICES": "eddy_cli.common",
    "OBSERVER_CHOICES": "eddy_cli.common",
    "START_CHOICES": "eddy_cli.common",
    "TUNING_CHOICES": "eddy_cli.common",
    "RANDOMIZE_CHOICES": "eddy_cli.common",
    "EXIT_USAGE": "eddy_cli.common",
    "EXIT_INTERRUPTED": "eddy_cli.common",
    "EXIT_BROKEN_PIPE": "eddy_cli.common",
    "terminal_safe": "eddy_cli.common",
    "describe_os_error": "eddy_cli.common",
    "parse_vector": "eddy_cli.common",
    "seed_type": "eddy_cli.common",
    "starts_type": "eddy_cli.common",
    "positive_float": "eddy_cli.common",
}
"""Names this module held before the commands moved out: old name -> where it lives now."""
_RENAMED = {"_compile_notice": "compile_notice", "_stop_on_signals": "stop_on_signals", "_system": "load_system"}


def __getattr__(name: str) -> Any:
    """The names moved to :mod:`eddy_cli.common`, for one more version, with a ``DeprecationWarning``."""
    new = _RENAMED.get(name, name)
    if name in _MOVED or name in _RENAMED:
        warnings.warn(
            f"eddy_cli.main.{name} is deprecated; use eddy_cli.common.{new}", DeprecationWarning, stacklevel=2
        )
        return getattr(common, new)
    raise AttributeError(f"module 'eddy_cli.main' has no attribute {name!r}")


if __name__ == "__main__":
    sys.exit(main())
