"""A run's output folder: created safely, written as trials finish, never mixed with another run's.

Layout of a folder (telemetry at the top level)::

    OUT/trials.jsonl        one JSON line per finished trial, appended (and flushed) as it finishes
    OUT/summary.json        rewritten at most every few seconds and at the end; "complete": false until the last
    OUT/trial_<seed>.csv    one per finished trial (eddy_gym.evaluation.telemetry columns)
    OUT/*.png               figures of the best and the worst trial, at the end

* A default folder ``runs/<YYYYmmdd-HHMMSS-ffffff>-<suffix>`` is created
  atomically (``mkdir`` without ``exist_ok``), so two runs started together
  never share one.
* An explicit folder that exists and is not empty is refused unless
  ``overwrite``; overwriting removes only the files a run writes
  (``summary.json``, ``trials.jsonl``, ``trial_*.csv``, the figures), never anything else.
  ``resume`` instead keeps the finished trials found there and adds to them.
* ``summary.json`` and the telemetry are written to a temporary name and renamed,
  so a reader (or an interrupted run) never sees half a file; ``trials.jsonl`` is
  only appended to, so at worst its last line is torn, and :func:`read_trials`
  skips such a line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import secrets
from datetime import datetime
from pathlib import Path
from time import monotonic
from typing import Any

from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.evaluation.runner import Evaluation, TrialResult, summarize
from eddy_gym.evaluation.telemetry import read_telemetry, write_telemetry

__all__ = [
    "RunFolder",
    "FolderNotEmptyError",
    "check_output_folder",
    "FIGURE_NAMES",
    "SUMMARY_INTERVAL_S",
    "default_run_dir",
    "read_trials",
    "finished_trials",
    "write_text_atomic",
]

FIGURE_NAMES = ("tracking", "path3d", "currents")
"""Figure stems; each is written as ``<stem>_best.png`` and ``<stem>_worst.png``."""
SUMMARY_INTERVAL_S = 5.0
"""Default least time (s, monotonic clock) between two rewrites of ``summary.json`` while trials run."""
SUMMARY = "summary.json"
TRIALS = "trials.jsonl"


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


class FolderNotEmptyError(FileExistsError):
    """An output folder that exists and already holds files, where a new run was asked for."""


def check_output_folder(path: str | Path, overwrite: bool = False) -> Path:
    """``path`` as a :class:`~pathlib.Path` once it is fit for a new run's output: missing, an empty
    folder, or (with ``overwrite``) any folder. Creates and removes nothing.

    :raises NotADirectoryError: ``path``, or the nearest of its parents that exists, is a file
        (``overwrite`` replaces a folder's files, never a file)
    :raises FolderNotEmptyError: ``path`` is a folder that is not empty and ``overwrite`` is False
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path} is a file, not a folder")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not path.exists() and not parent.is_dir():
        raise NotADirectoryError(f"{path}: {parent} is a file, not a folder")
    if path.is_dir() and not overwrite and any(path.iterdir()):
        raise FolderNotEmptyError(f"{path} exists and is not empty")
    return path


def _is_run_file(path: Path) -> bool:
    name = path.name
    if name.endswith(".part"):  # an interrupted write of one of the files below
        name = name[: -len(".part")]
    if name in (SUMMARY, TRIALS) or (name.startswith("trial_") and name.endswith(".csv")):
        return True
    return name.endswith(".png") and any(name.startswith(stem + "_") for stem in FIGURE_NAMES)


def read_trials(path: str | Path) -> list[dict[str, Any]]:
    """The trial records of a ``trials.jsonl`` file, in the order they were written.

    A last line that does not parse (torn by a kill in the middle of a write) is skipped, and so
    is a later record of a seed already read. A missing file reads as no trials.

    :raises ValueError: a line other than the last is not a trial record
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    lines = text.split("\n")
    records: list[dict[str, Any]] = []
    seen: set[int] = set()
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            TrialResult.from_dict(record)
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            if k == len(lines) - 1:  # the last line, without its newline: torn
                break
            raise ValueError(f"{path}: line {k + 1} is not a trial record: {exc}") from None
        if record["seed"] not in seen:
            seen.add(record["seed"])
            records.append(record)
    return records


def finished_trials(folder: str | Path) -> list[TrialResult]:
    """The finished trials recorded in a run folder: those of ``trials.jsonl``, then any other
    that only its ``summary.json`` lists (a folder written before ``trials.jsonl`` existed)."""
    folder = Path(folder)
    records = read_trials(folder / TRIALS)
    seen = {r["seed"] for r in records}
    try:
        doc = json.loads((folder / SUMMARY).read_text(encoding="utf-8"))
    except FileNotFoundError:
        doc = {}
    except ValueError as exc:
        raise ValueError(f"{folder / SUMMARY}: not a summary: {exc}") from None
    for r in doc.get("trials", []) if isinstance(doc, dict) else []:
        if isinstance(r, dict) and r.get("seed") not in seen:
            seen.add(r.get("seed"))
            records.append(r)
    return [TrialResult.from_dict(r) for r in records]


class RunFolder:
    """Where one evaluation writes; call :meth:`add` per finished trial and :meth:`finish` at the end.

    :param out: the folder, or None for a new unique ``runs/<time>-<suffix>``
    :param overwrite: allow an existing non-empty ``out`` (replacing only this run's kind of files)
    :param summary_interval_s: least time (s) between two rewrites of ``summary.json`` while
        trials run; 0 rewrites it after every trial. :meth:`start` and :meth:`finish` always write it
    :param resume: keep the finished trials recorded in ``out`` (:func:`finished_trials`) and add
        to them: the run then only needs the missing seeds. Not with ``overwrite``
    :raises FolderNotEmptyError: ``out`` exists, is not empty and neither ``overwrite`` nor ``resume`` is given
    :raises NotADirectoryError: ``out`` is a file
    :raises ValueError: ``overwrite`` with ``resume``, or ``resume`` finds a damaged ``trials.jsonl``
    """

    def __init__(
        self,
        out: str | Path | None,
        overwrite: bool = False,
        summary_interval_s: float = SUMMARY_INTERVAL_S,
        resume: bool = False,
    ) -> None:
        if overwrite and resume:
            raise ValueError("a run folder is either overwritten or resumed, not both")
        if not summary_interval_s >= 0:
            raise ValueError(f"summary_interval_s must be >= 0 s, got {summary_interval_s!r}")
        self.summary_interval_s = float(summary_interval_s)
        self.trials: list[TrialResult] = []
        self.header: dict[str, Any] = {}
        self._seeds: set[int] = set()
        self._last_summary = -math.inf
        if out is None:
            self.path = default_run_dir()
            return
        self.path = check_output_folder(out, overwrite=overwrite or resume)
        if resume:
            self.path.mkdir(parents=True, exist_ok=True)
            self.trials = finished_trials(self.path)
            self._seeds = {t.seed for t in self.trials}
            lines = "".join(json.dumps(t.as_dict()) + "\n" for t in self.trials)
            write_text_atomic(self.path / TRIALS, lines)  # without a torn last line, so appends stay whole lines
            return
        if overwrite and self.path.is_dir():
            for f in self.path.iterdir():
                if f.is_file() and _is_run_file(f):
                    f.unlink()
        self.path.mkdir(parents=True, exist_ok=True)

    @property
    def seeds(self) -> set[int]:
        """The seeds of the trials finished so far (those resumed included)."""
        return set(self._seeds)

    def start(self, ev: Evaluation) -> None:
        """Record the condition (system, policy, ...) and write the (incomplete) summary of the trials so far."""
        self.header = {k: getattr(ev, k) for k in ("system", "trajectory", "policy", "strategy", "config")}
        self._write_summary(self._evaluation(complete=False))

    def add(self, trial: TrialResult) -> None:
        """Write a finished trial's telemetry and its line of ``trials.jsonl``; rewrite the
        (incomplete) summary if ``summary_interval_s`` has passed since it was last written."""
        if trial.seed in self._seeds:
            return
        if trial.telemetry:
            write_telemetry(trial.telemetry, self.path / f"trial_{trial.seed}.csv")
        with open(self.path / TRIALS, "a", encoding="utf-8") as f:
            f.write(json.dumps(trial.as_dict()) + "\n")
            f.flush()
        self.trials.append(trial)
        self._seeds.add(trial.seed)
        if monotonic() - self._last_summary >= self.summary_interval_s:
            self._write_summary(self._evaluation(complete=False))

    def finish(self, ev: Evaluation, figures: bool = True) -> dict[str, Any]:
        """The final summary and the figures; returns the summary.

        The summary holds every trial of this folder (those :meth:`add` wrote, those resumed, and
        any of ``ev`` not added yet, which are added now), sorted by seed, with ``ev``'s condition
        and config; it is ``complete`` when ``ev`` is and every seed of its config has finished.
        """
        for trial in ev.trials:
            self.add(trial)
        trials = sorted(self.trials, key=lambda t: t.seed)
        config = ev.config
        expected = range(config["seed"], config["seed"] + config["trials"]) if _has_range(config) else None
        complete = ev.complete and (expected is None or set(expected) <= self._seeds)
        final = dataclasses.replace(ev, trials=trials, complete=complete)
        summary = self._write_summary(final)
        drawable = [t for t in trials if (self.path / f"trial_{t.seed}.csv").exists()]
        if figures and drawable:
            from eddy_gym.evaluation.figures import trial_figures

            for tag, trial in _best_and_worst(drawable).items():
                tel = read_telemetry(self.path / f"trial_{trial.seed}.csv")
                trial_figures(tel, trial, final, self.path, tag)
        return summary

    def discard_if_empty(self) -> None:
        """After a run that could not start: remove this run's summary and trial log (and the
        folder, if now empty)."""
        if self.trials:
            return
        for name in (SUMMARY, TRIALS):
            (self.path / name).unlink(missing_ok=True)
        if not any(self.path.iterdir()):
            self.path.rmdir()

    def _evaluation(self, complete: bool) -> Evaluation | None:
        if not self.header:
            return None
        trials = sorted(self.trials, key=lambda t: t.seed)
        return Evaluation(**self.header, trials=trials, complete=complete)

    def _write_summary(self, ev: Evaluation | None) -> dict[str, Any]:
        doc = summarize(ev) if ev is not None else {"trials": [], "complete": False}
        write_text_atomic(self.path / SUMMARY, json.dumps(doc, indent=2))
        self._last_summary = monotonic()
        return doc


def _has_range(config: dict[str, Any]) -> bool:
    seed, trials = config.get("seed"), config.get("trials")
    return all(isinstance(v, int) and not isinstance(v, bool) for v in (seed, trials))


def _best_and_worst(trials: list[TrialResult]) -> dict[str, TrialResult]:
    """The best-tracking trial and the worst one (a lost trial is worse than any finished one)."""

    def badness(t: TrialResult) -> tuple[int, float]:
        if t.lost:
            return (1, -t.duration_s)  # lost earliest is worst
        return (0, t.rmse_mm if t.rmse_mm is not None else float("inf"))

    ordered = sorted(trials, key=badness)
    return {"best": ordered[0], "worst": ordered[-1]}
