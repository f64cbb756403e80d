"""``eddy-gym sweep``: many training seeds and an optional hyperparameter search on Ray Tune.

Each Tune trial runs :func:`agents.train.train` once (one configuration, one seed) and reports its
final cube evaluation (validation seeds) as the trial's metric. The sweep folder ``DIR`` gets:

* ``results.csv``: one row per trial: trial id, status, seed, the searched values, steps, wall time,
  cube RMSE (mm), lost trials (with ``--eval-also`` also over all conditions), the score and, for a
  failed trial, its error;
* ``<algo>-<action>-<system>-best.zip`` with its ``.json`` (the metadata of every eddy-gym model,
  plus a ``sweep`` entry: trial, seed, configuration): the best trial's model, loadable with
  ``--policy``;
* ``models/<algo>-<action>-<system>[-c<config hash>]-s<seed>.zip`` with ``.json``: every finished
  trial's model (``python -m agents.report DIR/models/*.zip`` tables them against the baseline);
* ``tune/``: Ray Tune's experiment (each trial's reported metrics and its run folder as a Tune
  checkpoint); ``--resume`` restores it after an interruption and runs only the unfinished trials.

Score (lower is better): the RMSE in mm on the trials kept plus 100 mm per lost-trial fraction of
one (a lost trial weighs more than any realistic RMSE difference); all lost scores 200. With
``--eval-also`` the score has no unit and orders trials exactly as a trial's checkpoint choice does:
the lost trials over all conditions plus R / (1 + R), R the mean over conditions of RMSE / the
paper's controller's RMSE on the same validation seeds (so fewer lost trials first, then the lower
R). ``lost_total`` then counts the lost trials over all conditions (``lost`` and ``rmse_mm`` stay the
main condition's).
"""

from __future__ import annotations

import csv
import hashlib
import inspect
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import yaml
from ray import tune

from agents import train as _train
from agents.algorithms import ALGORITHMS
from agents.config import read_yaml
from agents.train import ENV_IDS, ENV_SYSTEMS, level_name, rmse_ratio
from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.evaluation.run_folder import check_output_folder

__all__ = [
    "SweepSettings", "load_search_space", "sweep", "score_of", "score_over_conditions", "RESULT_FIELDS", "EXPERIMENT",
]  # fmt: skip

EXPERIMENT = "tune"
"""The Tune experiment's folder name inside the sweep folder."""
RESULT_FIELDS = (
    "trial", "status", "seed", "steps", "selected_steps", "wall_s", "rmse_mm", "rmse_std_mm", "lost", "trials",
    "lost_total", "score", "error",
)  # fmt: skip
LOST_PENALTY_MM = 100.0
ALL_LOST_SCORE = 200.0
DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice", "grid")
REUSE_ACTORS = True
"""Run trials one after another in the same Ray worker: imports (torch, SB3, the compiled kernels)
happen once per worker, not once per trial (4 short trials: 42 s against 63 s, docs/benchmarks.md)."""
SELECT = ("final", "best")
"""Which model a trial keeps and reports: the last one, or the best periodic evaluation (``--eval-every``)."""
_TRAIN_DEFAULTS = {name: p.default for name, p in inspect.signature(_train.train).parameters.items()}
""":func:`agents.train.train`'s defaults: a sweep's trials train as a plain run does unless told otherwise."""
MODEL_FILES = ("model.zip", "model.json", "vecnormalize.pkl", "evaluations.csv", "config.yml", "curve.png")


def score_of(rmse_mm: float | None, lost: int, trials: int) -> float:
    """The sweep's scalar metric (mm, lower is better): RMSE kept + 100 mm x the lost fraction."""
    if rmse_mm is None or lost >= trials:
        return ALL_LOST_SCORE
    return float(rmse_mm) + LOST_PENALTY_MM * lost / trials


def score_over_conditions(conditions: Sequence[tuple[float | None, int, float | None]]) -> float:
    """The sweep's metric with ``--eval-also`` (no unit, lower is better), from each validation
    condition's (RMSE mm, lost trials, the paper's controller's RMSE mm there): the lost trials over
    all conditions plus R / (1 + R), R the mean over conditions of RMSE / the controller's RMSE.

    The second term lies in [0, 1), so the order is exactly a trial's checkpoint choice: fewer lost
    trials first, then the lower mean ratio. A condition without an RMSE (every trial lost) makes R
    infinite (the term 1); where the controller has no RMSE, the ratio is taken against 1 mm.
    """
    if not conditions:
        raise ValueError("score_over_conditions needs at least one validation condition")
    lost = sum(int(n) for _, n, _ in conditions)
    ratio = float(np.mean([rmse_ratio(rmse, ref) for rmse, _, ref in conditions]))  # train's own ratio
    return float(lost) + (ratio / (1.0 + ratio) if math.isfinite(ratio) else 1.0)


@dataclass
class SweepSettings:
    """What every trial of a sweep shares (paths absolute: Tune runs trials in their own folders)."""

    algo: str
    action: str | None
    env_id: str = _TRAIN_DEFAULTS["env_id"]
    timesteps: int | None = _TRAIN_DEFAULTS["timesteps"]
    config: str | None = _TRAIN_DEFAULTS["config"]
    overrides: list[str] = field(default_factory=list)
    eval_trials: int = _TRAIN_DEFAULTS["eval_trials"]
    eval_every: int = 0
    threads: int = _TRAIN_DEFAULTS["threads"]
    select: str = "final"
    imitation_steps: int = _TRAIN_DEFAULTS["imitation_steps"]
    eval_also: list[str] = field(default_factory=list)

    def check(self) -> None:
        if self.select not in SELECT:
            raise ValueError(f"unknown model selection {self.select!r}; choose one of {list(SELECT)}")
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of {list(ALGORITHMS)}")
        if self.env_id not in ENV_IDS:
            raise ValueError(f"unknown env id {self.env_id!r}; choose one of {list(ENV_IDS)}")
        if self.config is not None:
            path = Path(self.config)
            if not path.is_file():
                raise ValueError(f"config file {self.config!r} does not exist")
            self.config = str(path.resolve())


def load_search_space(path: str | Path) -> dict[str, dict[str, Any]]:
    """A search space from YAML: ``KEY: {DISTRIBUTION: ARGS}`` with the training config's keys.

    Keys are the config's, dotted for nested entries (``env_kwargs.randomize``,
    ``policy_kwargs.log_std_init``). Distributions: ``uniform: [lo, hi]``, ``loguniform: [lo, hi]``,
    ``randint: [lo, hi]`` (hi excluded), ``choice: [a, b, ...]``, ``grid: [a, b, ...]`` (every value,
    crossed with the seeds; a space with a grid is not searched by Optuna). A plain value fixes the key.
    """
    doc = read_yaml(path, "search file")
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f"search file {str(path)!r} must be a non-empty mapping of config keys to distributions")
    space: dict[str, dict[str, Any]] = {}
    for key, spec in doc.items():
        if not isinstance(key, str) or not key or any(not part for part in key.split(".")):
            raise ValueError(f"search file {str(path)!r}: bad key {key!r}")
        if key == "seed":
            raise ValueError(f"search file {str(path)!r}: 'seed' is set by --seeds, not searched")
        if not isinstance(spec, dict):
            space[key] = {"fixed": spec}
            continue
        if len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
            raise ValueError(
                f"search file {str(path)!r}: {key}: expected one of {list(DISTRIBUTIONS)} "
                f"(e.g. {{loguniform: [1.0e-5, 1.0e-3]}}; nested entries as dotted keys, "
                f"policy_kwargs.log_std_init), got {spec!r}"
            )
        kind, args = next(iter(spec.items()))
        if not isinstance(args, list) or not args:
            raise ValueError(f"search file {str(path)!r}: {key}: {kind} takes a non-empty list, got {args!r}")
        if kind in ("uniform", "loguniform", "randint"):
            args = [_number(a) for a in args]  # YAML reads 1e-5 (no decimal point) as a string
            number_types = int if kind == "randint" else (int, float)
            ok = len(args) == 2 and all(
                isinstance(a, number_types) and not isinstance(a, bool) and math.isfinite(a) for a in args
            )
            if not ok or not args[0] < args[1] or (kind == "loguniform" and args[0] <= 0):
                raise ValueError(
                    f"search file {str(path)!r}: {key}: {kind} takes [lo, hi]"
                    f"{' (integers)' if kind == 'randint' else ''} with lo < hi"
                    f"{' and lo > 0' if kind == 'loguniform' else ''}, got {args!r}"
                )
        space[key] = {kind: args}
    kinds = {next(iter(spec)) for spec in space.values()}
    if "grid" in kinds and kinds & {"uniform", "loguniform", "randint", "choice"}:
        raise ValueError(
            f"search file {str(path)!r}: a grid cannot be mixed with distributions (each seed would draw "
            "its own values); use grid for every searched key, or none"
        )
    return space


def _number(value: Any) -> Any:
    if isinstance(value, str):
        try:
            return int(value) if value.strip().lstrip("+-").isdigit() else float(value)
        except ValueError:
            return value
    return value


def _tune_space(space: dict[str, dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, spec in space.items():
        kind, args = next(iter(spec.items()))
        out[key] = {
            "fixed": lambda a: a,
            "uniform": lambda a: tune.uniform(float(a[0]), float(a[1])),
            "loguniform": lambda a: tune.loguniform(float(a[0]), float(a[1])),
            "randint": lambda a: tune.randint(int(a[0]), int(a[1])),
            "choice": lambda a: tune.choice(a),
            "grid": lambda a: tune.grid_search(a),
        }[kind](args)
    return out


def _overrides_of(config: dict[str, Any], keys: Iterable[str]) -> list[str]:
    """``--set`` strings for the searched keys of a Tune trial's config."""
    return [f"{key}={_yaml_value(config[key])}" for key in keys if key in config]


def _yaml_value(value: Any) -> str:
    """``value`` as YAML that reads back as the same value (``1e-05`` would read back as a string)."""
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix("...").strip()


def trial_threads(cpus_per_trial: float) -> int:
    """numba threads for the env of a trial that reserves ``cpus_per_trial`` CPUs: as many as it
    reserves (at least 1, at most numba's), so that trials running side by side do not share cores."""
    import numba

    return max(1, min(int(cpus_per_trial), int(getattr(numba.config, "NUMBA_NUM_THREADS", 1))))


def run_trial(
    config: dict[str, Any], settings: dict[str, Any], searched: Sequence[str], seed_start: int, cpus: float = 1.0
) -> None:
    """One Tune trial: train one seed of one configuration, report its cube evaluation and model.
    Its env steps on :func:`trial_threads` (``cpus``) threads.

    A trial restored with a checkpoint (it reported, but the sweep stopped before Tune recorded it
    as finished) reports that checkpoint again instead of training a second time.
    """
    import numba

    from agents.train import train

    numba.set_num_threads(trial_threads(cpus))

    done = tune.get_checkpoint()
    if done is not None:
        with done.as_directory() as folder:
            metrics = json.loads((Path(folder) / "metrics.json").read_text())
        tune.report(metrics, checkpoint=done)
        return
    seed = seed_start + int(config["__trial_index__"] if "__trial_index__" in config else config["seed"])
    s = SweepSettings(**settings)
    run = Path(tempfile.mkdtemp(prefix=f"eddy-sweep-s{seed}-"))
    try:
        t0 = time.perf_counter()
        meta = train(
            s.algo, s.env_id, s.action, s.timesteps, seed, run / "run", s.config,
            [*s.overrides, *_overrides_of(config, searched)], eval_every=s.eval_every, eval_trials=s.eval_trials,
            checkpoint_every=0, progress=False, threads=s.threads, imitation_steps=s.imitation_steps,
            eval_also=s.eval_also, command=_train_command(s, seed, config, searched), log=lambda _msg: None,
            compare_baseline=False,  # its lines go nowhere: save the trial a cube evaluation per condition
        )  # fmt: skip
        wall = time.perf_counter() - t0
        metrics = _keep(run / "run", run / "keep", meta, s, seed, wall)
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(str(run / "keep")))
    finally:
        shutil.rmtree(run, ignore_errors=True)


def _keep(run: Path, keep: Path, meta: dict[str, Any], s: SweepSettings, seed: int, wall: float) -> dict[str, Any]:
    """Fill ``keep`` with the trial's model (final or best), its files and ``metrics.json``; the metrics."""
    keep.mkdir()
    selected = s.select == "best" and (run / "best.zip").is_file()
    for name in MODEL_FILES:
        # the best model has no statistics file of its own: its metadata carries the normalisation
        if (run / name).is_file() and not (selected and name == "vecnormalize.pkl"):
            shutil.copy2(run / name, keep / name)
    if selected:
        meta = _best_of_run(run, meta)
        shutil.copy2(run / "best.zip", keep / "model.zip")
        write_text_atomic(keep / "model.json", json.dumps(meta, indent=2, default=str))
    v = meta["validation"]
    rmse = v["rmse_mm"]["mean"]
    score, lost_total = score_of(rmse, v["lost_trials"], s.eval_trials), None
    if "also" in v:  # --eval-also: the same weighing of conditions as the checkpoint choice
        refs = v["reference_rmse_mm"]
        conditions = [(rmse, v["lost_trials"], refs.get(level_name(v["randomize"])))]
        conditions += [(c["rmse_mm"], c["lost_trials"], refs.get(name)) for name, c in v["also"].items()]
        score = score_over_conditions(conditions)
        lost_total = sum(lost for _, lost, _ in conditions)
    metrics = {
        "seed": seed,
        "steps": meta["training"]["steps"],
        "selected_steps": meta["selected_at"]["steps"] if selected else meta["training"]["steps"],
        "wall_s": round(wall, 1),
        "train_wall_s": meta["training"]["wall_s"],
        "rmse_mm": rmse,
        "rmse_std_mm": v["rmse_mm"]["std"],
        "lost": v["lost_trials"],
        "trials": s.eval_trials,
        "lost_total": lost_total,
        "score": score,
    }
    metrics = {k: (float("nan") if val is None else val) for k, val in metrics.items()}
    write_text_atomic(keep / "metrics.json", json.dumps(metrics))
    return metrics


def _best_of_run(run: Path, final: dict[str, Any]) -> dict[str, Any]:
    """The metadata of a run's best periodic evaluation: train() completed ``best.json`` with the chosen
    evaluation's validation in every condition; the run's training record is the final one."""
    best = json.loads((run / "best.json").read_text())
    if "selection" not in best:
        raise ValueError(f"{run / 'best.json'} has no selection block: train() did not complete it")
    return {**final, **best, "training": final["training"]}


def _train_command(s: SweepSettings, seed: int, config: dict[str, Any], searched: Sequence[str]) -> list[str]:
    """The ``eddy-gym train`` command that reproduces one trial (its model's recorded command).

    Ray sets ``OMP_NUM_THREADS`` to the trial's CPUs; the command carries it, because the BLAS thread
    count changes the last bits of the simulation, and a marginal trial can end otherwise.
    """
    threads = os.environ.get("OMP_NUM_THREADS")
    cmd = [*(["env", f"OMP_NUM_THREADS={threads}"] if threads else []), "eddy-gym", "train", "--algo", s.algo, "--env", s.env_id, "--seed", str(seed), "--eval-every", str(s.eval_every),
           "--eval-trials", str(s.eval_trials), "--threads", str(s.threads)]  # fmt: skip
    if s.action:
        cmd += ["--action", s.action]
    if s.timesteps is not None:
        cmd += ["--timesteps", str(s.timesteps)]
    if s.imitation_steps:
        cmd += ["--imitate", str(s.imitation_steps)]
    for level in s.eval_also:
        cmd += ["--eval-also", level]
    if s.config:
        cmd += ["--config", s.config]
    for item in [*s.overrides, *_overrides_of(config, searched)]:
        cmd += ["--set", item]
    return [*cmd, "--out", "DIR"]


def check_sweep(settings: SweepSettings, space: dict[str, dict[str, Any]], seeds: int, samples: int,
                seed_start: int) -> None:  # fmt: skip
    """Everything a trial would refuse, checked once before Ray starts (``ValueError``, one line)."""
    import inspect

    from agents.algorithms import algorithm_class, default_policy
    from agents.config import TrainConfig, apply_overrides, default_config, load_config
    from agents.train import check_training_options

    settings.check()
    if seeds < 1 or samples < 1:
        raise ValueError(f"--seeds and --samples must be >= 1, got {seeds} and {samples}")
    if seed_start + seeds > 10**5:
        raise ValueError(f"training seeds must be < 100000: --first-seed {seed_start} with --seeds {seeds}")
    searched = [k for k, spec in space.items() if next(iter(spec)) not in ("fixed", "grid")]
    if samples > 1 and not searched:
        raise ValueError(
            f"--samples {samples} needs a search space with distributions to sample; without one each sample "
            "would repeat the same trials"
        )
    path = Path(settings.config) if settings.config else default_config(settings.algo, settings.action or "residual")
    if not path.is_file():
        raise ValueError(f"no shipped config for {settings.algo} at the {settings.action!r} level; give --config FILE")
    entry = apply_overrides(load_config(path, settings.env_id), settings.overrides)
    accepted = inspect.signature(algorithm_class(settings.algo).__init__).parameters
    for probe in _probes(space):
        cfg = TrainConfig.parse(
            apply_overrides(entry, _overrides_of(probe, probe)), settings.env_id, settings.algo, settings.action,
            default_policy(settings.algo),
        )  # fmt: skip
        unknown = sorted(set(cfg.hyperparams) - set(accepted))
        if unknown:
            raise ValueError(f"{settings.algo} does not take the hyperparameter(s) {unknown}")
        randomize = cfg.env_kwargs.get("randomize", False)
        check_training_options(settings.algo, cfg, settings.imitation_steps, settings.eval_also, randomize)


def _probes(space: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Configurations that touch every value a grid or choice can take (bounds for the ranges)."""
    listed: dict[str, list[Any]] = {}
    for key, spec in space.items():
        kind, args = next(iter(spec.items()))
        listed[key] = [args] if kind == "fixed" else list(args) if kind in ("grid", "choice") else [args[0]]
    width = max((len(v) for v in listed.values()), default=1)
    return [{k: v[min(i, len(v) - 1)] for k, v in listed.items()} for i in range(width)]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def sweep(
    settings: SweepSettings,
    seeds: int,
    out: str | Path,
    search: str | Path | None = None,
    samples: int = 1,
    seed_start: int = 0,
    address: str | None = None,
    cpus_per_trial: float = 1.0,
    max_concurrent: int | None = None,
    resume: bool = False,
    verbose: int = 1,
) -> SweepOutcome:
    """Run a sweep (or resume one); returns the rows written to ``DIR/results.csv`` and the trial count.

    :param seeds: training seeds per configuration (``seed_start`` ... ``seed_start + seeds - 1``)
    :param search: a search-space YAML (:func:`load_search_space`); Optuna suggests ``samples``
        configurations (each trained over every seed; Optuna sees their mean score), unless the
        space has a ``grid``, which is crossed with the seeds instead
    :param address: a Ray cluster (``ray://HOST:10001`` or ``auto``); None starts Ray on this machine
    :param cpus_per_trial: Ray CPUs each trial reserves (torch threads: ``settings.threads``; the env's
        numba threads: :func:`trial_threads`)
    :param max_concurrent: at most this many trials at once (default: as many as the CPUs allow)
    """
    import ray

    root = Path(out).resolve()
    experiment = root / EXPERIMENT
    if resume:
        if not (experiment / "sweep.json").is_file():
            raise ValueError(f"resume: no sweep to resume in {str(out)!r} (no {EXPERIMENT}/sweep.json)")
        if not tune.Tuner.can_restore(str(experiment)):
            raise ValueError(f"resume: {str(experiment)!r} holds no Tune experiment state to restore")
        saved = json.loads((experiment / "sweep.json").read_text())
        settings = SweepSettings(**saved["settings"])
        space, seeds, samples, seed_start = saved["space"], saved["seeds"], saved["samples"], saved["seed_start"]
        cpus_per_trial = saved.get("cpus_per_trial", cpus_per_trial)
    else:
        check_output_folder(out)  # FolderNotEmptyError: the caller says how to go on (another folder, resume)
        space = load_search_space(search) if search is not None else {}
        check_sweep(settings, space, seeds, samples, seed_start)
    if cpus_per_trial <= 0:
        raise ValueError(f"cpus_per_trial must be > 0, got {cpus_per_trial}")
    root.mkdir(parents=True, exist_ok=True)
    searched = sorted(space)
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=verbose > 1, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ValueError(
                f"cannot start or reach Ray at {address or 'this machine'!r}: {_first_line(exc)}"
            ) from None
    try:
        trainable = tune.with_resources(
            tune.with_parameters(
                run_trial, settings=asdict(settings), searched=searched, seed_start=seed_start, cpus=cpus_per_trial
            ),
            {"cpu": cpus_per_trial},
        )
        if resume:
            tuner = tune.Tuner.restore(str(experiment), trainable, resume_unfinished=True, resume_errored=False)
        else:
            tuner = _new_tuner(trainable, space, seeds, samples, seed_start, root, max_concurrent, verbose)
            experiment.mkdir(parents=True, exist_ok=True)
            doc = {
                "settings": asdict(settings),
                "space": space,
                "seeds": seeds,
                "samples": samples,
                "seed_start": seed_start,
                "cpus_per_trial": cpus_per_trial,
            }
            write_text_atomic(experiment / "sweep.json", json.dumps(doc, indent=2))
        grid = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    rows = _rows(grid, searched, seed_start)
    _write_results(root / "results.csv", rows, searched)
    _export_models(rows, root, settings, searched)
    _keep_best(rows, root, settings, searched)
    return SweepOutcome(rows, expected_trials(space, seeds, samples))


@dataclass
class SweepOutcome:
    """A sweep's rows (those of ``results.csv``) and how many trials the whole sweep has."""

    rows: list[dict[str, Any]]
    expected: int

    @property
    def missing(self) -> int:
        """Trials not finished or failed: unfinished, or not yet created when the sweep stopped."""
        return self.expected - sum(r["status"] in ("TERMINATED", "ERROR") for r in self.rows)


def expected_trials(space: dict[str, dict[str, Any]], seeds: int, samples: int) -> int:
    """The number of trials of a sweep: seeds x samples, times every grid combination."""
    n = seeds * samples
    for spec in space.values():
        if next(iter(spec)) == "grid":
            n *= len(spec["grid"])
    return n


def startup_trials(samples: int) -> int:
    """Configurations Optuna draws at random before its TPE model guides it: half the samples, at most 10."""
    return max(1, min(10, samples // 2))


def _new_tuner(trainable: Any, space: dict, seeds: int, samples: int, seed_start: int, root: Path,
               max_concurrent: int | None, verbose: int) -> Any:  # fmt: skip
    param_space = _tune_space(space)
    # load_search_space refuses a grid mixed with distributions: any distribution means a search
    if any(next(iter(spec)) not in ("fixed", "grid") for spec in space.values()):
        from optuna.samplers import TPESampler
        from ray.tune.search import Repeater
        from ray.tune.search.optuna import OptunaSearch

        # TPE's default of 10 random configurations first would leave a small search all random
        sampler = TPESampler(seed=0, n_startup_trials=startup_trials(samples))
        # Repeater runs each suggested configuration once per seed and tells Optuna their mean score
        search_alg = Repeater(OptunaSearch(sampler=sampler), repeat=seeds, set_index=True)
        tune_config = tune.TuneConfig(
            metric="score", mode="min", search_alg=search_alg, num_samples=samples * seeds,
            max_concurrent_trials=max_concurrent or 0, reuse_actors=REUSE_ACTORS,
        )  # fmt: skip
    else:
        param_space["seed"] = tune.grid_search(list(range(seeds)))
        tune_config = tune.TuneConfig(
            metric="score",
            mode="min",
            num_samples=samples,
            max_concurrent_trials=max_concurrent or 0,
            reuse_actors=REUSE_ACTORS,
        )
    run_config = tune.RunConfig(
        name=EXPERIMENT, storage_path=str(root), verbose=verbose,
        failure_config=tune.FailureConfig(max_failures=0, fail_fast=False),
        callbacks=[ResultsWriter(root / "results.csv", sorted(space), seed_start)],
    )  # fmt: skip
    return tune.Tuner(trainable, param_space=param_space, tune_config=tune_config, run_config=run_config)


def _row(
    trial_id: str,
    status: str,
    metrics: dict[str, Any],
    config: dict[str, Any],
    error: str | None,
    checkpoint: str | None,
    searched: Sequence[str],
    seed_start: int,
) -> dict[str, Any]:
    row: dict[str, Any] = {"trial": trial_id, "status": status}
    idx = config.get("__trial_index__", config.get("seed"))
    row["seed"] = None if idx is None else seed_start + int(idx)
    for key in ("steps", "selected_steps", "wall_s", "rmse_mm", "rmse_std_mm", "lost", "trials", "lost_total", "score"):
        val = metrics.get(key)
        row[key] = None if val is None or (isinstance(val, float) and math.isnan(val)) else val
    row["error"] = error
    for key in searched:
        row[f"config.{key}"] = config.get(key)
    row["_checkpoint"] = checkpoint
    return row


def _rows(grid: Any, searched: Sequence[str], seed_start: int) -> list[dict[str, Any]]:
    """The rows of a finished (or interrupted) Tune run, sorted by trial id."""
    rows = []
    for result in grid:
        m = result.metrics or {}
        error = None if result.error is None else _one_line(result.error)
        status = "ERROR" if error else ("TERMINATED" if "score" in m else "UNFINISHED")
        checkpoint = None if result.checkpoint is None else result.checkpoint.path
        trial_id = m.get("trial_id") or Path(result.path).name
        config = result.config or _params_of(Path(result.path))
        rows.append(_row(trial_id, status, m, config, error, checkpoint, searched, seed_start))
    return sorted(rows, key=lambda r: str(r["trial"]))


def _params_of(trial_dir: Path) -> dict[str, Any]:
    """A trial's configuration from its folder (Tune leaves ``result.config`` empty for some unfinished trials)."""
    try:
        return json.loads((trial_dir / "params.json").read_text())
    except (OSError, ValueError):
        return {}


class ResultsWriter(tune.Callback):
    """A Tune callback that rewrites ``results.csv`` each time a trial finishes or fails (watch it fill)."""

    def __init__(self, path: Path, searched: Sequence[str], seed_start: int) -> None:
        self.path, self.searched, self.seed_start = path, list(searched), seed_start

    def _write(self, trials: Sequence[Any], done: Any, done_status: str) -> None:
        rows = []
        for t in trials:
            m = t.last_result or {}
            # the callback runs before Tune sets the finishing trial's own status
            tstatus = done_status if t is done else t.status
            error = _one_line(t.get_error()) if tstatus == "ERROR" and t.get_error() is not None else None
            status = tstatus if tstatus in ("TERMINATED", "ERROR") else "UNFINISHED"
            if status == "TERMINATED" and "score" not in m:
                status = "UNFINISHED"
            ckpt = t.checkpoint.path if t.checkpoint is not None else None
            rows.append(_row(t.trial_id, status, m, t.config or {}, error, ckpt, self.searched, self.seed_start))
        _write_results(self.path, sorted(rows, key=lambda r: str(r["trial"])), self.searched)

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._write(trials, trial, "TERMINATED")

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._write(trials, trial, "ERROR")


def _one_line(error: BaseException) -> str:
    cause: BaseException = error
    while getattr(cause, "cause", None) is not None:  # RayTaskError wraps the trial's own exception
        cause = cast(Any, cause).cause  # the checked attribute (BaseException declares none)
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}"


def _write_results(path: Path, rows: list[dict[str, Any]], searched: Sequence[str]) -> None:
    fields = [*RESULT_FIELDS, *(f"config.{k}" for k in searched)]
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow({k: "" if row.get(k) is None else row[k] for k in fields})
    tmp.replace(path)


def best_row(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The finished trial with the lowest score, the metric Tune and Optuna minimise (None if none)."""
    done = [r for r in rows if r["status"] == "TERMINATED" and r.get("_checkpoint")]
    if not done:
        return None
    return min(done, key=lambda r: (r["score"], str(r["trial"])))


def model_name(settings: SweepSettings, row: dict[str, Any], searched: Sequence[str]) -> str:
    """``<algo>-<action>-<system>[-c<hash of the searched values>]-s<seed>``: one group per configuration."""
    base = f"{settings.algo}-{settings.action or 'model'}-{ENV_SYSTEMS[settings.env_id]}"
    if searched:
        values = json.dumps({k: row.get(f"config.{k}") for k in searched}, sort_keys=True, default=str)
        base += f"-c{hashlib.sha1(values.encode()).hexdigest()[:6]}"
    return f"{base}-s{row['seed']}"


def _export_models(rows: list[dict[str, Any]], root: Path, settings: SweepSettings, searched: Sequence[str]) -> None:
    """Every finished trial's model as ``DIR/models/<name>.zip`` with its metadata, for ``agents.report``."""
    folder = root / "models"
    taken: set[str] = set()
    for row in rows:
        if row["status"] != "TERMINATED" or not row.get("_checkpoint"):
            continue
        folder.mkdir(exist_ok=True)
        src = _visible(Path(row["_checkpoint"]))
        name = model_name(settings, row, searched)
        if name in taken:  # Optuna suggested the same configuration twice: keep both
            name = f"{name.rsplit('-s', 1)[0]}-{row['trial']}-s{row['seed']}"
        taken.add(name)
        meta = json.loads((src / "model.json").read_text())
        meta["sweep"] = _sweep_entry(row, searched, settings.select)
        shutil.copy2(src / "model.zip", folder / f"{name}.zip")
        write_text_atomic(folder / f"{name}.json", json.dumps(meta, indent=2, default=str))


def _visible(checkpoint: Path) -> Path:
    """A trial checkpoint's folder, which must be readable here (one-line error otherwise)."""
    if not (checkpoint / "model.zip").is_file():
        raise ValueError(
            f"trial checkpoint {str(checkpoint)!r} is not readable from this machine: on a cluster (and with "
            "ray://), --out must be a folder every node and this machine see at the same path"
        )
    return checkpoint


def _sweep_entry(row: dict[str, Any], searched: Sequence[str], select: str) -> dict[str, Any]:
    return {
        "trial": row["trial"],
        "select": select,
        "seed": row["seed"],
        "config": {k: row.get(f"config.{k}") for k in searched},
        "rmse_mm": row["rmse_mm"],
        "lost": row["lost"],
        **({"lost_total": row["lost_total"]} if row.get("lost_total") is not None else {}),
        "score": row["score"],
        "results": "results.csv",
    }


def _keep_best(rows: list[dict[str, Any]], root: Path, settings: SweepSettings, searched: Sequence[str]) -> None:
    best = best_row(rows)
    if best is None:
        return
    src = _visible(Path(best["_checkpoint"]))
    name = f"{settings.algo}-{settings.action or 'model'}-{ENV_SYSTEMS[settings.env_id]}-best"
    meta = json.loads((src / "model.json").read_text())
    meta["sweep"] = _sweep_entry(best, searched, settings.select)
    shutil.copy2(src / "model.zip", root / f"{name}.zip")
    write_text_atomic(root / f"{name}.json", json.dumps(meta, indent=2, default=str))
