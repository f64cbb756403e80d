"""A run's output folder: created safely, written as trials finish, never mixed with another run's.

Layout of a folder (telemetry at the top level)::

    OUT/summary.json        rewritten after every trial; "complete": false until the last
    OUT/trial_<seed>.csv    one per finished trial (eddy_gym.telemetry columns)
    OUT/*.png               figures of the best and the worst trial, at the end

* A default folder ``runs/<YYYYmmdd-HHMMSS-ffffff>-<suffix>`` is created
  atomically (``mkdir`` without ``exist_ok``), so two runs started together
  never share one.
* An explicit folder that exists and is not empty is refused unless
  ``overwrite``; overwriting removes only the files a run writes
  (``summary.json``, ``trial_*.csv``, the figures), never anything else.
* Every file is written to a temporary name and renamed, so a reader (or an
  interrupted run) never leaves half a file.
"""

from __future__ import annotations

import json
import secrets
from datetime import datetime
from pathlib import Path
from typing import Any

from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.evaluation import Evaluation, TrialResult, summarize
from eddy_gym.telemetry import read_telemetry, write_telemetry

__all__ = ["RunFolder", "FIGURE_NAMES", "default_run_dir", "write_text_atomic"]

FIGURE_NAMES = ("tracking", "path3d", "currents")
"""Figure stems; each is written as ``<stem>_best.png`` and ``<stem>_worst.png``."""


def default_run_dir(root: str | Path = "runs") -> Path:
    """A new, unique folder under ``root`` named by the time (to the microsecond) and a random suffix."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        path = root / f"{datetime.now().strftime('%Y%m%d-%H%M%S-%f')}-{secrets.token_hex(3)}"
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise OSError(f"could not create a unique run folder under {root}")


def _is_run_file(path: Path) -> bool:
    name = path.name
    if name.endswith(".part"):  # an interrupted write of one of the files below
        name = name[: -len(".part")]
    if name == "summary.json" or (name.startswith("trial_") and name.endswith(".csv")):
        return True
    return name.endswith(".png") and any(name.startswith(stem + "_") for stem in FIGURE_NAMES)


class RunFolder:
    """Where one evaluation writes; call :meth:`add` per finished trial and :meth:`finish` at the end.

    :param out: the folder, or None for a new unique ``runs/<time>-<suffix>``
    :param overwrite: allow an existing non-empty ``out`` (replacing only this run's kind of files)
    :raises FileExistsError: ``out`` exists, is not empty and ``overwrite`` is False
    :raises NotADirectoryError: ``out`` is a file
    """

    def __init__(self, out: str | Path | None, overwrite: bool = False) -> None:
        if out is None:
            self.path = default_run_dir()
        else:
            self.path = Path(out)
            if self.path.exists() and not self.path.is_dir():
                raise NotADirectoryError(f"--out {self.path} is a file, not a folder")
            if self.path.is_dir() and any(self.path.iterdir()):
                if not overwrite:
                    raise FileExistsError(
                        f"--out {self.path} exists and is not empty: choose another folder or pass --overwrite"
                    )
                for f in self.path.iterdir():
                    if f.is_file() and _is_run_file(f):
                        f.unlink()
            self.path.mkdir(parents=True, exist_ok=True)
        self.trials: list[TrialResult] = []
        self.header: dict[str, Any] = {}

    def start(self, ev: Evaluation) -> None:
        """Record the condition (system, policy, ...) and write an empty, incomplete summary."""
        self.header = {k: getattr(ev, k) for k in ("system", "trajectory", "policy", "strategy", "config")}
        self._write_summary(complete=False)

    def add(self, trial: TrialResult) -> None:
        """Write a finished trial's telemetry and the updated (incomplete) summary."""
        if trial.telemetry:
            write_telemetry(trial.telemetry, self.path / f"trial_{trial.seed}.csv")
        self.trials.append(trial)
        self._write_summary(complete=False)

    def finish(self, ev: Evaluation, figures: bool = True) -> dict[str, Any]:
        """The final summary (``complete`` as the evaluation says) and the figures; returns the summary."""
        summary = self._write_summary(complete=ev.complete, ev=ev)
        if figures and ev.trials:
            from eddy_gym.figures import trial_figures

            for tag, trial in _best_and_worst(ev.trials).items():
                tel = read_telemetry(self.path / f"trial_{trial.seed}.csv")
                trial_figures(tel, trial, ev, self.path, tag)
        return summary

    def discard_if_empty(self) -> None:
        """After a run that could not start: remove this run's summary (and the folder, if now empty)."""
        if self.trials:
            return
        (self.path / "summary.json").unlink(missing_ok=True)
        if not any(self.path.iterdir()):
            self.path.rmdir()

    def _write_summary(self, complete: bool, ev: Evaluation | None = None) -> dict[str, Any]:
        if ev is None:
            ev = Evaluation(**self.header, trials=self.trials) if self.header else None  # type: ignore[arg-type]
        doc = summarize(ev) if ev is not None else {"trials": []}
        doc["complete"] = bool(complete)
        doc["trials"] = sorted(doc["trials"], key=lambda t: t["seed"])
        write_text_atomic(self.path / "summary.json", json.dumps(doc, indent=2))
        return doc


def _best_and_worst(trials: list[TrialResult]) -> dict[str, TrialResult]:
    """The best-tracking trial and the worst one (a lost trial is worse than any finished one)."""

    def badness(t: TrialResult) -> tuple[int, float]:
        if t.lost:
            return (1, -t.duration_s)  # lost earliest is worst
        return (0, t.rmse_mm if t.rmse_mm is not None else float("inf"))

    ordered = sorted(trials, key=badness)
    return {"best": ordered[0], "worst": ordered[-1]}
