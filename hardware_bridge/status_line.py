"""A live one-line status on a terminal for ``rollout`` and ``emulate``.

:class:`RolloutStatus` is what a rollout reports after each control update (SI units: s, m);
:func:`format_rollout_status` and :func:`format_emulator_status` turn a snapshot into one line
(mm and ms at this edge); :class:`StatusLine` rewrites that line in place at most every
``interval_s`` (a carriage return, padded to the last line's width) and only when its stream is a
terminal, so logs and pipes get nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = ["RolloutStatus", "StatusLine", "format_rollout_status", "format_emulator_status", "STATUS_INTERVAL_S"]

STATUS_INTERVAL_S = 0.5
"""Least time between two redraws of the status line (s)."""


@dataclass(frozen=True)
class RolloutStatus:
    """A rollout after one control update.

    :param t_s: time since the rollout started (s)
    :param phase: ``"hold"`` (open-loop hold, before the hand-over) or ``"policy"``
    :param policy_t_s: time since the hand-over (s; NaN before it)
    :param duration_s: the policy phase's planned length (s)
    :param rmse_m: RMS of the measured position's error to the reference since the settle (m; None
        before there is one)
    :param late_updates: updates that started more than half a period after their due time
    :param missed_updates: whole periods skipped because the loop fell behind
    :param fix_rate: fraction of the last second's updates that had a new camera fix
    :param rejected_fixes: fixes the localizer rejected so far
    """

    t_s: float
    phase: str
    policy_t_s: float
    duration_s: float
    rmse_m: float | None
    late_updates: int
    missed_updates: int
    fix_rate: float
    rejected_fixes: int


def format_rollout_status(s: RolloutStatus) -> str:
    """One line: time, phase (and its progress), RMSE so far (mm), late and missed updates, fix rate."""
    if s.phase == "policy":
        phase = f"policy {s.policy_t_s:5.1f}/{s.duration_s:g} s"
    else:
        phase = "hold (waiting for a steady fix)"
    rmse = "-" if s.rmse_m is None else f"{s.rmse_m * 1e3:.3f} mm"
    return (
        f"t {s.t_s:6.1f} s | {phase} | RMSE {rmse} | late {s.late_updates}, missed {s.missed_updates} | "
        f"fixes {s.fix_rate:4.0%} (rejected {s.rejected_fixes})"
    )


def format_emulator_status(truth: dict[str, Any], counters: Any, t_s: float) -> str:
    """One line of an emulator: time (s), driver state, the true position (mm), commands and trips."""
    p = truth["position"] * 1e3
    return (
        f"t {t_s:6.1f} s | driver {truth['state']} | sphere at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"
        f"{' LOST' if truth['lost'] else ''} | {counters.connections} connections, {counters.sets} sets, "
        f"{counters.trips} trips, {counters.errors} bad requests"
    )


class StatusLine:
    """Rewrites one line of ``stream`` in place; silent unless ``enabled`` and ``stream`` is a terminal.

    :param stream: where to draw (the CLI uses stderr, so stdout keeps only the results)
    :param enabled: False for ``--no-progress``
    :param interval_s: least time between redraws (s)
    :param clock: monotonic seconds
    """

    def __init__(
        self,
        stream: TextIO,
        enabled: bool = True,
        interval_s: float = STATUS_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        isatty = getattr(stream, "isatty", None)
        self.stream = stream
        self.active = bool(enabled and callable(isatty) and isatty())
        self.interval_s = float(interval_s)
        self.clock = clock
        self._last = -float("inf")
        self._width = 0

    def show(self, text: str, force: bool = False) -> bool:
        """Draw ``text`` unless the last redraw was under ``interval_s`` ago (``force``: regardless);
        returns whether it drew."""
        if not self.active:
            return False
        now = self.clock()
        if not force and now - self._last < self.interval_s:
            return False
        self._last = now
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)
        return True

    def close(self) -> None:
        """End the line (if one was drawn), so what is printed next starts on its own line."""
        if self.active and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
