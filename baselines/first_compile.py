"""A first run's compile of the PID + SQP controller, split over two processes.

On an empty numba cache the controller's two kernels cost most of a first run: the allocation
(:func:`baselines.compiled_controller.allocate_rows`, the SQP and its multistart) about 20 s on
one core of a 2-core machine, the filter and PID (:func:`~baselines.compiled_controller.request_rows`)
about 15 s.  :func:`start` launches a second Python process that compiles the allocation kernel
into the cache for a policy's record layouts, by signature, without running it;
:func:`finish` compiles the filter kernel in this process meanwhile and then waits for the other
one, so that the policy's first update loads both from the cache.  Nothing is computed by the
helper: it only writes the same machine code this process would have compiled (the record types
come from the same constructors, and the kernel cache's symbol tags and save lock keep two
processes' entries apart), so every number is the same.

The record layouts (and so the kernels' signatures) depend on the coil system, the observer
(6 or 7 filter states) and the allocator's fallback starts, not on the strategy, the start or
the trajectory: the helper builds ``PidSqpPolicy(system, "min-delta", observer=...,
start="zero")``, which needs no island search.  It is worth it only with a second core and an
empty cache; where it fails, the policy's first update compiles what is missing, as without it.
``EDDY_GYM_COMPILE_HELPER=0`` turns it off (one process compiles everything, as before).

Usage of the helper: ``python -m baselines.first_compile SYSTEM OBSERVER`` (a system name or
calibration file, and ``paper`` or ``force-scale``).
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import numba
import numpy as np

from baselines.compiled_controller import allocate_rows, request_rows
from baselines.controller_rows import ControllerRows

__all__ = ["wanted", "start", "finish", "stop", "allocation_args", "request_args", "HELPER_TIMEOUT_S", "HELPER_SWITCH"]

HELPER_SWITCH = "EDDY_GYM_COMPILE_HELPER"
"""The environment variable that turns the helper off when set to ``0``."""

HELPER_TIMEOUT_S = 600.0
"""How long :func:`finish` waits for the helper before stopping it (s)."""


def allocation_args(rows: ControllerRows) -> tuple[Any, ...]:
    """Arguments of the types :meth:`ControllerRows.allocate` passes to ``allocate_rows`` (one zero row)."""
    n = rows.policy.system.n_coils
    batch = np.zeros((1, rows.policy.layout.size))
    return batch, np.zeros((1, n), np.float32), rows._records(1)[0:1], rows.settings, np.zeros((1, 3)), \
        rows.plan_times, rows.plan_currents  # fmt: skip


def request_args(rows: ControllerRows) -> tuple[Any, ...]:
    """Arguments of the types :meth:`ControllerRows.request` passes to ``request_rows`` (one zero row)."""
    return np.zeros((1, rows.policy.layout.size)), rows._records(1)[0:1], rows.settings, rows.model


def _signature(args: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(numba.typeof(a) for a in args)


def wanted() -> bool:
    """Whether :func:`start` launches a helper: not on a single core, where it would only slow this
    process down, nor where ``EDDY_GYM_COMPILE_HELPER`` is ``0``."""
    return (os.cpu_count() or 1) >= 2 and os.environ.get(HELPER_SWITCH) != "0"


def start(system: str, observer: str) -> subprocess.Popen[bytes] | None:
    """Launch the helper that compiles the allocation kernel for ``system`` (a name or calibration
    file) and ``observer``; None where it is not :func:`wanted` or cannot start."""
    if not wanted():
        return None
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "baselines.first_compile", system, observer],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError:
        return None


def finish(policy: Any, helper: subprocess.Popen[bytes] | None) -> None:
    """Compile ``policy``'s filter kernel here, then wait for ``helper`` (stopped if it outlasts
    :data:`HELPER_TIMEOUT_S`, or if this process is interrupted)."""
    try:
        rows = getattr(policy, "_state", None)
        if isinstance(rows, ControllerRows):
            request_rows.compile(_signature(request_args(rows)))
        if helper is not None:
            helper.wait(timeout=HELPER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pass
    finally:
        stop(helper)


def stop(helper: subprocess.Popen[bytes] | None) -> None:
    """Stop ``helper`` now if it still runs (the command failed before it was needed)."""
    if helper is not None and helper.poll() is None:
        helper.kill()
        helper.wait()


def _compile_allocation(system: str, observer: str) -> None:
    from baselines.pid_sqp_policy import PidSqpPolicy
    from eddy_gym.calibration import load_system

    policy = PidSqpPolicy(load_system(system), "min-delta", observer=observer, start="zero")
    allocate_rows.compile(_signature(allocation_args(policy._state)))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python -m baselines.first_compile SYSTEM OBSERVER")
    _compile_allocation(sys.argv[1], sys.argv[2])
