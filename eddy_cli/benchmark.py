"""``eddy-gym benchmark``: policies x conditions on the same seeds, with intervals and paired tests.

Each cell (one policy on one condition) is the run ``eddy-gym evaluate`` makes with that policy's
flags and the condition's plant option on seeds ``seed .. seed + trials - 1``
(:func:`eddy_cli.evaluation_run.run_condition`), written to ``OUT/runs/<policy slug>/<condition>/``.
Then ``OUT/benchmark.csv``, ``OUT/paired.csv``, ``OUT/report.md`` and ``OUT/rmse.png`` are built
from the cells' trial records (:mod:`eddy_gym.evaluation.benchmark_tables`). ``OUT/benchmark.json`` records
the settings at the start, so ``--resume`` can check that it finishes the same benchmark; it then
runs only the seeds a cell has not finished.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from eddy_cli.common import add_commands
from eddy_cli.evaluation_run import resolve_checked, run_condition
from eddy_cli.plant_options import plant_kwargs
from eddy_cli.policy_spec import PolicySpec, parse_policy_spec
from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.calibration import load_system
from eddy_gym.evaluation import MAX_SEED, MAX_TRIALS
from eddy_gym.evaluation import benchmark_tables as tables
from eddy_gym.evaluation.compute_environment import compute_environment
from eddy_gym.evaluation.figures import benchmark_figure
from eddy_gym.evaluation.run_folder import RunFolder, check_output_folder, default_run_dir, finished_trials
from eddy_gym.tasks.trajectories import TRAJECTORIES

__all__ = [
    "CONDITIONS",
    "BenchmarkSettings",
    "BenchmarkOutcome",
    "run_benchmark",
    "condition_env_kwargs",
    "record_model_results",
]

CONDITIONS: dict[str, tuple[str | None, str]] = {
    "nominal": (None, "nominal"),
    "default": ("default", "nominal"),
    "wide": ("wide", "nominal"),
    "rig": (None, "rig"),
}
"""Each condition's ``--randomize`` level and ``--plant``, as evaluate takes them."""
DEFAULT_TRIALS = 100
SETTINGS = "benchmark.json"
OUTPUTS = (SETTINGS, "benchmark.csv", "paired.csv", "report.md", "rmse.png")
"""The files a benchmark writes at the top of its folder (``--overwrite`` replaces only these and the cells' run files)."""
_SETTING_KEYS = ("policies", "conditions", "system", "trajectory", "trials", "seed")


def condition_env_kwargs(condition: str) -> dict[str, Any]:
    """The env arguments of a condition: what evaluate's plant options make of its flags."""
    randomize, plant = CONDITIONS[condition]
    return plant_kwargs(argparse.Namespace(randomize=randomize, plant=plant, plant_file=None, plant_set=[]))


@dataclass(frozen=True)
class BenchmarkSettings:
    """What a benchmark runs: every policy on every condition, ``trials`` trials from ``seed``.
    The first policy is the baseline of the paired comparisons."""

    policies: tuple[PolicySpec, ...]
    conditions: tuple[str, ...] = ("nominal",)
    system: str = "5coil"
    trajectory: str = "cube"
    trials: int = DEFAULT_TRIALS
    seed: int = 0

    @classmethod
    def parse(
        cls,
        policies: Sequence[str],
        conditions: Sequence[str] = ("nominal",),
        system: str = "5coil",
        trajectory: str = "cube",
        trials: int = DEFAULT_TRIALS,
        seed: int = 0,
    ) -> BenchmarkSettings:
        """Settings from ``--policy`` texts and the rest; checked (:meth:`check`).

        :raises ValueError: a bad policy spec or another bad setting
        """
        specs = tuple(parse_policy_spec(p) for p in policies)
        settings = cls(specs, tuple(conditions), system, trajectory, int(trials), int(seed))
        settings.check()
        return settings

    def check(self) -> None:
        """:raises ValueError: no policy, a policy or condition given twice, two policies sharing
        a folder name, an unknown condition or trajectory, trials or seed out of range"""
        if not self.policies:
            raise ValueError("give at least one --policy")
        seen: dict[str, str] = {}
        for p in self.policies:
            if p.canonical in seen:
                raise ValueError(f"--policy {p.text!r} runs the same policy as --policy {seen[p.canonical]!r}")
            seen[p.canonical] = p.text
        slugs: dict[str, str] = {}
        for p in self.policies:
            if p.slug in slugs:
                raise ValueError(
                    f"--policy {p.text!r} and --policy {slugs[p.slug]!r} would share the folder runs/{p.slug}: "
                    "rename one of the model files"
                )
            slugs[p.slug] = p.text
        if not self.conditions:
            raise ValueError("give at least one --condition")
        for c in self.conditions:
            if c not in CONDITIONS:
                raise ValueError(f"unknown condition {c!r}; choose from {', '.join(CONDITIONS)}")
        if len(set(self.conditions)) != len(self.conditions):
            raise ValueError(f"a --condition is given twice: {', '.join(self.conditions)}")
        if self.trajectory not in TRAJECTORIES:
            raise ValueError(f"unknown trajectory {self.trajectory!r}; choose from {', '.join(sorted(TRAJECTORIES))}")
        if not 1 <= self.trials <= MAX_TRIALS:
            raise ValueError(f"--trials must be in [1, {MAX_TRIALS}], got {self.trials}")
        if not 0 <= self.seed <= MAX_SEED - self.trials:
            raise ValueError(f"--seed must be in [0, {MAX_SEED - self.trials}], got {self.seed}")

    def record(self) -> dict[str, Any]:
        """The settings as ``benchmark.json`` records them (policies in their canonical form)."""
        return {
            "policies": [p.canonical for p in self.policies],
            "conditions": list(self.conditions),
            "system": self.system,
            "trajectory": self.trajectory,
            "trials": self.trials,
            "seed": self.seed,
        }

    def command(self, out: Path) -> str:
        """An ``eddy-gym benchmark`` command line that runs these settings into ``out``."""
        argv = ["eddy-gym", "benchmark"]
        for p in self.policies:
            argv += ["--policy", p.text]
        for c in self.conditions:
            argv += ["--condition", c]
        argv += ["--system", self.system, "--trajectory", self.trajectory]
        argv += ["--trials", str(self.trials), "--seed", str(self.seed), "--out", str(out)]
        return shlex.join(argv)


@dataclass
class BenchmarkOutcome:
    """What a benchmark run left in ``out``: ``complete`` when every cell has all its trials."""

    out: Path
    complete: bool
    finished: int
    """Trials finished over all cells (those of an earlier, resumed run included)."""
    expected: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    paired: list[dict[str, Any]] = field(default_factory=list)


def _flags(key: str, value: Any) -> str:
    if key in ("policies", "conditions"):
        flag = "--policy" if key == "policies" else "--condition"
        return " ".join(f"{flag} {v}" for v in value)
    return f"--{key} {value}"


def _prepare(out: Path, settings: BenchmarkSettings, resume: bool, overwrite: bool) -> dict[str, Any] | None:
    """Check (and for a new run, clear and record) the benchmark folder; the recorded settings when resuming."""
    check_output_folder(out, overwrite=True)  # a file is refused even when resuming or overwriting
    if resume:
        try:
            recorded = json.loads((out / SETTINGS).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"--resume: {out} holds no {SETTINGS}: no benchmark to finish there") from None
        except ValueError as exc:
            raise ValueError(f"--resume: {out / SETTINGS} is not a benchmark record: {exc}") from None
        given = settings.record()
        for key in _SETTING_KEYS:
            if recorded.get(key) != given[key]:
                raise ValueError(
                    f"--resume: {out} was started with {_flags(key, recorded.get(key))}, "
                    f"not {_flags(key, given[key])}: give the settings it was started with"
                )
        return recorded
    check_output_folder(out, overwrite=overwrite)
    if overwrite:
        for name in OUTPUTS:
            for path in (out / name, out / f"{name}.part"):
                path.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    return None


def _write_record(out: Path, settings: BenchmarkSettings, command: str, complete: bool) -> None:
    doc = {**settings.record(), "command": command, "complete": complete}
    write_text_atomic(out / SETTINGS, json.dumps(doc, indent=2))


def run_benchmark(
    settings: BenchmarkSettings,
    out: str | Path | None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    stop: Callable[[], bool] | None = None,
    command: str | None = None,
) -> BenchmarkOutcome:
    """Run (or, with ``resume``, finish) a benchmark into ``out`` and write its tables, report and figure.

    Everything is checked before any folder is created or any trial runs: the settings, the
    system, every policy (resolved and checked against the env, as evaluate does), and the folder.
    Cells run condition by condition, every policy on a condition before the next condition.

    :param out: the benchmark folder; None for a new ``runs/<time>-<suffix>`` (not with ``resume``)
    :param resume: finish the benchmark in ``out``: its ``benchmark.json`` must hold these settings;
        only the seeds a cell has not finished run
    :param overwrite: allow a non-empty ``out`` that is not resumed (replacing only benchmark files)
    :param progress: one tqdm bar over every trial of every cell
    :param stop: polled between control updates; True ends the run with the finished trials kept
        (each unfinished cell's summary ``"complete": false``) and the tables of what finished
    :param command: the command line the report shows (default: one equivalent to ``settings``)
    :raises ValueError: bad settings, an unknown policy or system, resume settings that differ
    :raises FolderNotEmptyError: ``out`` is not empty and neither ``resume`` nor ``overwrite`` is given
        (:func:`~eddy_gym.evaluation.run_folder.check_output_folder`)
    :raises NotADirectoryError: ``out`` is a file
    """
    if resume and overwrite:
        raise ValueError("--resume and --overwrite do not combine: --resume keeps the finished trials")
    if resume and out is None:
        raise ValueError("--resume needs --out DIR, the folder of the benchmark to finish")
    settings.check()
    system = load_system(settings.system)
    what = {p.slug: f"--policy {p.text}" for p in settings.policies}
    fresh = {p.slug: resolve_checked(p.choice, system, settings.trajectory, what[p.slug]) for p in settings.policies}
    env_kwargs = {c: condition_env_kwargs(c) for c in settings.conditions}
    path = default_run_dir() if out is None else Path(out)
    recorded = _prepare(path, settings, resume, overwrite)
    if command is None:
        command = settings.command(path)
    shown = str(recorded.get("command", command)) if recorded else command
    _write_record(path, settings, shown, complete=False)

    seeds = range(settings.seed, settings.seed + settings.trials)
    cells = [(c, p) for c in settings.conditions for p in settings.policies]

    def cell_dir(condition: str, spec: PolicySpec) -> Path:
        return path / "runs" / spec.slug / condition

    def done(condition: str, spec: PolicySpec) -> set[int]:
        d = cell_dir(condition, spec)
        return {t.seed for t in finished_trials(d) if t.seed in seeds} if d.is_dir() else set()

    initial = sum(len(done(c, p)) for c, p in cells) if resume else 0
    bar = tqdm(
        total=len(cells) * settings.trials, initial=initial, desc="benchmark", unit="trial", disable=not progress
    )
    try:
        for condition, spec in cells:
            if stop is not None and stop():
                break
            d = cell_dir(condition, spec)
            missing: list[int] | None = None  # None: every seed
            if resume:
                missing = sorted(set(seeds) - done(condition, spec))
                if not missing and _summary_complete(d):
                    continue  # finished before: its files stay as they are
                folder = RunFolder(d, resume=True)
            else:
                folder = RunFolder(d, overwrite=overwrite)
            policy = fresh.pop(spec.slug) if spec.slug in fresh else resolve_checked(
                spec.choice, system, settings.trajectory, what[spec.slug]
            )  # fmt: skip
            run_condition(
                spec.choice, policy, folder, system, settings.system, settings.trajectory, settings.trials,
                settings.seed, env_kwargs[condition], seeds=missing, progress=False, stop=stop,
                on_trial=lambda _trial: bar.update(1), figures=False, extra_config={"condition": condition},
            )  # fmt: skip
    finally:
        bar.close()
    return _write_outputs(path, settings, cells, shown, resumed=resume)


def _summary_complete(folder: Path) -> bool:
    try:
        return json.loads((folder / "summary.json").read_text(encoding="utf-8")).get("complete") is True
    except (OSError, ValueError, AttributeError):
        return False


def _write_outputs(
    out: Path,
    settings: BenchmarkSettings,
    cells: list[tuple[str, PolicySpec]],
    command: str,
    resumed: bool,
) -> BenchmarkOutcome:
    """The tables, the figure, the report and the final record, from every cell's trial records."""
    seeds = range(settings.seed, settings.seed + settings.trials)
    trials: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for condition, spec in cells:
        d = out / "runs" / spec.slug / condition
        found = finished_trials(d) if d.is_dir() else []
        trials[spec.slug, condition] = [t.as_dict() for t in sorted(found, key=lambda t: t.seed) if t.seed in seeds]
    rows = [tables.cell_row(p.slug, c, trials[p.slug, c]) for c, p in cells]
    base = settings.policies[0]
    paired = [
        tables.paired_row(p.slug, base.slug, c, trials[p.slug, c], trials[base.slug, c])
        for c, p in cells
        if p.slug != base.slug
    ]
    tables.write_csv(out / "benchmark.csv", tables.BENCHMARK_COLUMNS, rows)
    tables.write_csv(out / "paired.csv", tables.PAIRED_COLUMNS, paired)
    rmse = {key: tables.kept_rmse(v) for key, v in trials.items()}
    benchmark_figure(rows, rmse, out / "rmse.png")
    finished = sum(len(v) for v in trials.values())
    expected = len(cells) * settings.trials
    complete = finished == expected
    notes = []
    if not complete:
        notes.append(
            f"Unfinished: {finished} of {expected} trials ran. Finish it with the same command and --resume; "
            "the tables below cover the finished trials."
        )
    elif resumed:
        notes.append("Finished with --resume: the trials an earlier run finished were kept, only the missing ones ran.")
    report = tables.report_markdown(
        rows, paired, command, compute_environment(), {p.slug: p.text for p in settings.policies}, notes
    )
    write_text_atomic(out / "report.md", report)
    _write_record(out, settings, command, complete)
    return BenchmarkOutcome(out, complete, finished, expected, rows, paired)


def record_model_results(out: Path, settings: BenchmarkSettings) -> list[Path]:
    """Write each trained model's per-trial results of every condition of a finished benchmark into
    the model's metadata (``results``: what ``tests/test_shipped_models.py`` re-runs), with the
    first policy's per-trial RMSE as the baseline; returns the models written."""
    from agents.report import record_entry

    recorded = json.loads((out / SETTINGS).read_text(encoding="utf-8"))
    if not recorded.get("complete"):
        raise ValueError(f"--record: the benchmark in {out} is not complete")
    seeds = range(settings.seed, settings.seed + settings.trials)

    def per_trial(spec: PolicySpec, condition: str) -> tuple[list[float | None], int]:
        found = sorted(finished_trials(out / "runs" / spec.slug / condition), key=lambda t: t.seed)
        rows = [t for t in found if t.seed in seeds]
        return [None if t.lost else t.rmse_mm for t in rows], sum(t.lost for t in rows)

    written = []
    for spec in settings.policies:
        model = Path(spec.choice.name)
        if model.suffix not in (".zip", ".onnx") or not model.with_suffix(".json").is_file():
            continue
        for condition in settings.conditions:
            randomize, plant = CONDITIONS[condition]
            rmse, lost = per_trial(spec, condition)
            kept = [r for r in rmse if r is not None]
            entry: dict[str, Any] = {
                "trajectory": settings.trajectory,
                "randomize": randomize,
                "seed": settings.seed,
                "trials": settings.trials,
                "rmse_mm": {
                    "mean": float(sum(kept) / len(kept)) if kept else None,
                    "std": float(_std(kept)) if len(kept) > 1 else None,
                },
                "lost_trials": lost,
                "rmse_per_trial": rmse,
                "baseline_rmse_per_trial": per_trial(settings.policies[0], condition)[0],
                "baseline": settings.policies[0].text,
                "command": recorded.get("command"),
            }
            if plant != "nominal":
                entry["plant"] = plant
            record_entry(model, entry)
        written.append(model)
    return written


def _std(values: list[float]) -> float:
    m = sum(values) / len(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))


def __getattr__(name: str) -> Any:
    """``add_benchmark_command``, moved to :mod:`eddy_cli.commands.evaluate`, for one more version."""
    if name == "add_benchmark_command":
        warnings.warn(
            "eddy_cli.benchmark.add_benchmark_command is deprecated; the command is eddy_cli.commands.evaluate.BENCHMARK",
            DeprecationWarning,
            stacklevel=2,
        )
        from eddy_cli.commands.evaluate import BENCHMARK  # the command module imports this one

        return lambda sub: add_commands(sub, BENCHMARK)
    raise AttributeError(f"module 'eddy_cli.benchmark' has no attribute {name!r}")
