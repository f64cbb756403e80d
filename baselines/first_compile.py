"""A first run's compile of the PID + SQP controller, split over two processes.

On an empty numba cache the controller's kernels cost most of a first run: the allocation
(:func:`baselines.compiled_controller.allocate_rows`, the SQP and its multistart) about 10-13 s on
one core of a 2-core machine, the filter and PID (:func:`~baselines.compiled_controller.request_rows`)
about 4-7 s, and the island search that picks each trial's start
(:func:`baselines.margin_kernel.margin_sqp`) about 5-8 s.  :class:`SplitCompile` launches a second
Python process that compiles the island search's SQP and then the allocation kernel into the
cache, by signature, without running them.  Meanwhile :meth:`SplitCompile.prepare` compiles the
filter kernel in this process, for a stand-in policy of the same record layout, and whatever else
the command passes it (such as the env's kernels); by then the island search's SQP is usually in
the cache, so the policy's first island search (when it is built, or at the first episode start)
loads it; :meth:`SplitCompile.finish` then waits for the other process, so that the policy's first
update loads the allocation too.  Nothing is computed by the
helper: it only writes the machine code this process would have compiled (the record types come
from the same constructors, and the kernel cache's symbol tags and save lock,
:mod:`eddy_gym.kernels.cache`, keep two processes' entries apart), so every number is the same.
Whatever is not in the cache yet when this process needs it, this process compiles itself.

The record layouts (and so the kernels' signatures) depend on the coil system and the observer
(6 or 7 filter states), not on the strategy, the start, the trajectory or the plant: the helper
builds ``PidSqpPolicy(system, "min-delta", observer=..., start="zero")``, which needs no island
search (:func:`allocation_signature`).  It is worth it only with a second core; where it fails,
the policy's first update compiles what is missing, as without it, and :meth:`SplitCompile.finish`
says so.  It is not used where the save lock does nothing (no POSIX ``fcntl``), with numba's JIT
disabled, or where ``EDDY_GYM_COMPILE_HELPER=0``.

Usage of the helper: ``python -m baselines.first_compile SYSTEM OBSERVER`` (a system name or
calibration file, and ``paper`` or ``force-scale``).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from types import TracebackType
from typing import Any

import numba
import numpy as np

from baselines.compiled_controller import allocate_rows, request_rows
from baselines.controller_rows import ControllerRows
from baselines.margin_kernel import MAX_ITERATIONS, margin_sqp

__all__ = [
    "SplitCompile",
    "wanted",
    "usable_cores",
    "allocation_signature",
    "allocation_args",
    "request_args",
    "island_search_signature",
    "HELPER_TIMEOUT_S",
    "HELPER_SWITCH",
]

HELPER_SWITCH = "EDDY_GYM_COMPILE_HELPER"
"""The environment variable that turns the helper off when set to ``0``."""

HELPER_TIMEOUT_S = 120.0
"""How long :meth:`SplitCompile.finish` waits for the helper (s; it needs about 13 s alone on 2 cores)
before stopping it; the first update then compiles what is missing."""


def usable_cores() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def wanted() -> bool:
    """Whether a helper is launched: a second core, numba's JIT on, the cache's save lock available
    (POSIX), and ``EDDY_GYM_COMPILE_HELPER`` not ``0``."""
    return (
        usable_cores() >= 2
        and os.environ.get(HELPER_SWITCH) != "0"
        and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
        and importlib.util.find_spec("fcntl") is not None
    )


def allocation_args(rows: ControllerRows) -> tuple[Any, ...]:
    """Arguments of the types :meth:`ControllerRows.allocate` passes to ``allocate_rows`` (one zero row)."""
    n = rows.policy.system.n_coils
    one = rows.blank(1)
    return (np.zeros((1, rows.policy.layout.size)), np.zeros((1, n), np.float32), one, rows.settings,
            np.zeros((1, 3)), rows.plan_times, rows.plan_currents)  # fmt: skip


def request_args(rows: ControllerRows) -> tuple[Any, ...]:
    """Arguments of the types :meth:`ControllerRows.request` passes to ``request_rows`` (one zero row)."""
    return np.zeros((1, rows.policy.layout.size)), rows.blank(1), rows.settings, rows.model


def signature(args: tuple[Any, ...]) -> tuple[Any, ...]:
    """numba's types of ``args``: the signature a call with them compiles."""
    return tuple(numba.typeof(a) for a in args)


def island_search_signature(system: Any) -> tuple[Any, ...]:
    """The :func:`~baselines.margin_kernel.margin_sqp` signature of every island search on ``system``
    (a name, file or :class:`~eddy_gym.calibration.CoilSystem`), of the types
    :func:`~baselines.margin_kernel.island_candidates` passes (one zero start at the workspace centre)."""
    from baselines.islands import StabilityModel
    from eddy_gym.calibration import load_system

    s = load_system(system)
    model = StabilityModel(s, s.workspace_center, 1.0)
    starts = np.zeros((1, s.n_coils + 1))
    ends = np.empty_like(starts)
    return signature((model.q, model.m, np.zeros(3), starts[0], float(s.current_limit), int(MAX_ITERATIONS), ends[0]))


def allocation_signature(system: Any, observer: str) -> tuple[Any, ...]:
    """The ``allocate_rows`` signature of every pid-sqp policy on ``system`` (a name, file or
    :class:`~eddy_gym.calibration.CoilSystem`) with ``observer``: what the helper compiles."""
    return signature(allocation_args(_stand_in(system, observer).controller_rows))


def _stand_in(system: Any, observer: str) -> Any:
    """A pid-sqp policy with the record layouts of every one on ``system`` with ``observer``, built
    without an island search."""
    from baselines.pid_sqp_policy import PidSqpPolicy

    return PidSqpPolicy(system, "min-delta", observer=observer, start="zero")


class SplitCompile:
    """The helper process of one command (a context manager: leaving it stops the helper).

    :param system: the coil system, as the command was given it (a name or calibration file)
    :param observer: the pid-sqp policy's observer
    :param command: the helper's command line (default ``python -m baselines.first_compile SYSTEM OBSERVER``)
    """

    def __init__(self, system: str, observer: str, command: list[str] | None = None) -> None:
        self.helper: subprocess.Popen[bytes] | None = None
        self._log = tempfile.TemporaryFile()
        try:
            self.helper = subprocess.Popen(
                command or [sys.executable, "-m", "baselines.first_compile", system, observer],
                stdout=subprocess.DEVNULL,
                stderr=self._log,
            )
        except OSError:
            self.helper = None

    @property
    def running(self) -> bool:
        """Whether a helper was started (and so the notice may say so)."""
        return self.helper is not None

    def prepare(self, system: Any, observer: str, also: Callable[[], object] | None = None) -> None:
        """Before the policy is built: compile the filter kernel here for a stand-in policy with the
        same record layout (``system``, ``observer``), then call ``also`` (more compiling for this
        process while the helper compiles the island search and the allocation)."""
        request_rows.compile(signature(request_args(_stand_in(system, observer).controller_rows)))
        if also is not None:
            also()

    def finish(self, policy: Any) -> None:
        """Compile ``policy``'s filter kernel here (nothing, after :meth:`prepare`), then wait for the
        helper (at most :data:`HELPER_TIMEOUT_S`); say on stderr if it failed, since this process
        then compiles the allocation itself."""
        rows = getattr(policy, "controller_rows", None)
        if isinstance(rows, ControllerRows):
            request_rows.compile(signature(request_args(rows)))
        if self.helper is None:
            return
        try:
            code = self.helper.wait(timeout=HELPER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            code = None
        if code != 0:
            self._log.seek(0)
            last = (self._log.read().decode(errors="replace").strip().splitlines() or [""])[-1][:200]
            why = f"exit {code}: {last}" if code is not None else f"still running after {HELPER_TIMEOUT_S:.0f} s"
            print(f"eddy-gym: the compile helper failed ({why}); compiling the allocation here", file=sys.stderr)

    def stop(self) -> None:
        """Stop the helper if it still runs (asked to stop first, so numba can remove its temporary files)."""
        if self.helper is not None and self.helper.poll() is None:
            self.helper.terminate()
            try:
                self.helper.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.helper.kill()
                self.helper.wait()
        self._log.close()

    def __enter__(self) -> SplitCompile:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def _compile_island_search(system: str) -> None:
    margin_sqp.compile(island_search_signature(system))


def _compile_allocation(system: str, observer: str) -> None:
    allocate_rows.compile(allocation_signature(system, observer))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python -m baselines.first_compile SYSTEM OBSERVER")
    _compile_island_search(sys.argv[1])  # first: the other process needs it when it builds the policy
    _compile_allocation(sys.argv[1], sys.argv[2])
