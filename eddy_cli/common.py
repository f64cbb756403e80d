"""What every ``eddy-gym`` command shares: the parser class, argument types, the user-facing error
and exit statuses, output helpers, the compile notice and the signal handling.

Imports only light modules (no simulation, controllers, torch or Ray), so ``eddy-gym --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

import eddy_gym
from eddy_gym.evaluation.run_folder import FolderNotEmptyError

__all__ = [
    "CliError",
    "Parser",
    "Command",
    "add_commands",
    "EXIT_USAGE",
    "EXIT_INTERRUPTED",
    "EXIT_BROKEN_PIPE",
    "STRATEGY_CHOICES",
    "OBSERVER_CHOICES",
    "POLICY_NAMES",
    "START_CHOICES",
    "TUNING_CHOICES",
    "RANDOMIZE_CHOICES",
    "terminal_safe",
    "describe_os_error",
    "out_folder_error",
    "missing_extra",
    "exit_missing_extra",
    "typed",
    "seed_type",
    "starts_type",
    "positive_float",
    "nonneg_float",
    "port_type",
    "parse_vector",
    "check_range",
    "load_system",
    "default_of",
    "print_table",
    "fmt",
    "compile_notice",
    "kernels_cached",
    "StopFlag",
    "stop_on_signals",
]

# Choices for the help text, written here so that `eddy-gym --help` does not load the controllers
# or the compiled kernels; tests check they equal baselines.STRATEGIES and RANDOMIZATION_LEVELS.
STRATEGY_CHOICES = ("min-delta", "min-power", "reference")
POLICY_NAMES = ("pid-sqp", "open-loop", "open-loop-online")
"""The built-in policies ``--policy`` takes besides a trained model's path."""
OBSERVER_CHOICES = ("paper", "force-scale")
START_CHOICES = ("island", "zero")
TUNING_CHOICES = ("paper", "tuned")
RANDOMIZE_CHOICES = ("default", "wide")

EXIT_USAGE = 2
"""Bad input: arguments, files, paths (one line on stderr)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C (128 + SIGINT), as a shell reports it."""
EXIT_BROKEN_PIPE = 141
"""The reader of stdout went away (128 + SIGPIPE), as a shell reports a process killed by SIGPIPE."""


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none to show (None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """Argument errors on one line (``eddy-gym evaluate: error: ...; see --help``), exit status 2;
    every command's help shows its defaults."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {terminal_safe(message)} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


@dataclass(frozen=True)
class Command:
    """One ``eddy-gym`` subcommand: its name, its line in ``eddy-gym --help``, and the function that
    declares its flags on its parser (and sets ``run``, the function that runs it). The flags are
    declared only when the command is chosen, so their defaults can be read from libraries that
    take seconds to import (the controllers, the agents, the bridge) without slowing the others."""

    name: str
    help: str
    flags: Callable[[argparse.ArgumentParser], None]
    description: str | None = None


def add_commands(sub: Any, *commands: Command) -> None:
    """Add ``commands`` to the subparsers ``sub``, their flags declared now."""
    for command in commands:
        command.flags(sub.add_parser(command.name, help=command.help, description=command.description))


def terminal_safe(text: object) -> str:
    """``str(text)`` with control and other non-printable characters escaped (``\\x1b``), never raw."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))


def describe_os_error(exc: OSError) -> str:
    """One line for an ``OSError``: what went wrong and the path(s), e.g. ``Is a directory: 'runs'``."""
    if exc.strerror and exc.filename is not None:
        names = repr(str(exc.filename)) + (f" -> {str(exc.filename2)!r}" if exc.filename2 is not None else "")
        return f"{exc.strerror}: {names}"
    return str(exc)


def out_folder_error(
    exc: OSError, remedy: str = "choose another folder or pass --overwrite", flag: str = "--out"
) -> CliError:
    """The one line for an output folder :func:`~eddy_gym.evaluation.run_folder.check_output_folder`
    refused, naming the flag that gave it (``--out runs/a exists and is not empty: <remedy>``);
    any other ``OSError`` as :func:`describe_os_error` words it."""
    if isinstance(exc, FolderNotEmptyError):
        return CliError(f"{flag} {exc}: {remedy}")
    if isinstance(exc, NotADirectoryError) and exc.filename is None:
        return CliError(f"{flag} {exc}")
    return CliError(describe_os_error(exc))


def missing_extra(what: str, extra: str, exc: ImportError) -> str:
    """The line for a command whose library needs an optional extra that is not installed."""
    return f"{what} (pip install 'eddy-gym[{extra}]'): {exc}"


def exit_missing_extra(p: argparse.ArgumentParser, what: str, extra: str, exc: ImportError) -> NoReturn:
    """Exit 2 with :func:`missing_extra`'s line, while ``p``'s flags are being declared."""
    p.exit(EXIT_USAGE, f"{p.prog}: error: {terminal_safe(missing_extra(what, extra, exc))}\n")


def typed(convert: Callable[[str], Any], check: Callable[[Any], bool], allowed: str) -> Callable[[str], Any]:
    """An argparse ``type=``: ``convert`` the text, then refuse it unless ``check`` holds."""

    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {allowed}, got {text!r}") from None
        if not check(value):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return value

    parse.__name__ = allowed  # argparse names the type in some messages
    return parse


seed_type = typed(int, lambda v: v >= 0, "an integer >= 0")
"""Random seeds: integers >= 0 (numpy refuses negative ones)."""
starts_type = typed(int, lambda v: v >= 1, "an integer >= 1")
positive_float = typed(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
nonneg_float = typed(float, lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")
port_type = typed(int, lambda v: 0 <= v < 65536, "a port in 0-65535")


def parse_vector(text: str, length: int | None, what: str) -> np.ndarray:
    """Parse ``"1,2,3"`` into floats, checking the count and finiteness."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise CliError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if length is not None and values.size != length:
        raise CliError(f"{what}: expected {length} values, got {values.size} in {text!r}")
    if not np.all(np.isfinite(values)):
        raise CliError(f"{what}: values must be finite, got {text!r}")
    return values


def check_range(name: str, value: int, low: int, high: int) -> None:
    """Refuse an integer flag outside ``[low, high]``."""
    if not low <= value <= high:
        raise CliError(f"{name} must be in [{low}, {high}], got {value}")


def load_system(name: str) -> eddy_gym.CoilSystem:
    """Load a bundled system or a calibration file; its validation errors become :class:`CliError`."""
    try:
        return eddy_gym.load_system(name)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(describe_os_error(exc)) from None


def default_of(owner: Callable[..., Any], name: str) -> Any:
    """The library's default of parameter (or dataclass field) ``name`` of ``owner``: a flag's
    default read where it is defined, not typed again."""
    return inspect.signature(owner).parameters[name].default


def print_table(rows: list[list[Any]], header: list[str]) -> None:
    """Print ``rows`` under ``header`` as left-aligned columns, with a rule below the header."""
    widths = [max(len(str(r[k])) for r in rows + [header]) for k in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths)))


def fmt(x: float | None, digits: int = 3) -> str:
    """A number to ``digits`` decimals; ``-`` for None or NaN."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def kernels_cached(cache: Path | None = None) -> bool:
    """Whether numba's cache (``cache``, else ``NUMBA_CACHE_DIR`` if set, else beside the code) holds
    the simulation's kernels: a run that is not the first."""
    return any((cache if cache is not None else _cache_folder()).rglob("stages.step-*.nbi"))


def compile_notice(cache: Path | None = None, split: bool = False) -> bool:
    """Say once that the first run compiles the simulation kernels (numba caches them on disk, in
    ``NUMBA_CACHE_DIR`` if set, else beside the code); returns whether it said so.

    :param split: a second process compiles the controller's allocation meanwhile
        (:mod:`baselines.first_compile`), which shortens the wait"""
    where = cache if cache is not None else _cache_folder()
    if kernels_cached(where):
        return False
    print(
        f"eddy-gym: first run: compiling the simulation and controller kernels into numba's cache ({where}); "
        + (
            "this takes about 20-35 s on a 2-core machine (the island search and the controller's allocation compile in a second process), "
            if split
            else "this takes about 30-50 s on a 2-core machine, "
        )
        + "once: later runs load them in about a second...",
        file=sys.stderr,
        flush=True,
    )
    return True


def _cache_folder() -> Path:
    """Where numba caches the env's kernels: ``NUMBA_CACHE_DIR`` if set, else beside the code."""
    from eddy_gym.envs import stages  # the kernels themselves: not at startup

    root = os.environ.get("NUMBA_CACHE_DIR")
    return Path(root) if root else Path(stages.__file__).resolve().parent / "__pycache__"


class StopFlag:
    """Set by Ctrl-C (SIGINT) or SIGTERM; remembers which, for the exit status (128 + signal).

    Call it to poll (True once a signal came); :meth:`wait` blocks until one comes.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._event = threading.Event()

    def __call__(self) -> bool:
        return self.signum is not None

    def set(self, signum: int) -> None:
        """Record ``signum`` and wake :meth:`wait`."""
        self.signum = signum
        self._event.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until a signal came or ``timeout`` s passed (None: no limit); returns whether one came."""
        return self._event.wait(timeout)

    @property
    def exit_status(self) -> int:
        return 128 + (self.signum or signal.SIGINT)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopFlag]:
    """Turn Ctrl-C and SIGTERM into a flag the run polls (between control updates, so an interrupt
    never lands inside compiled code) or waits on; the previous handlers come back afterwards."""
    flag = StopFlag()

    def handler(signum: int, frame: object) -> None:
        flag.set(signum)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
