"""``eddy-gym evaluate``, ``reproduce`` and ``benchmark``: policies run for trials in simulation,
into run folders (the runs themselves: :mod:`eddy_cli.evaluation_run`, :mod:`eddy_cli.reproduce`,
:mod:`eddy_cli.benchmark`)."""

from __future__ import annotations

import argparse
import shlex
import sys
from contextlib import ExitStack
from typing import TYPE_CHECKING, Any

import numpy as np

from eddy_cli.benchmark import CONDITIONS, DEFAULT_TRIALS, BenchmarkSettings, record_model_results, run_benchmark
from eddy_cli.common import (
    OBSERVER_CHOICES,
    POLICY_NAMES,
    RANDOMIZE_CHOICES,
    START_CHOICES,
    STRATEGY_CHOICES,
    TUNING_CHOICES,
    CliError,
    Command,
    check_range,
    compile_notice,
    default_of,
    fmt,
    kernels_cached,
    load_system,
    out_folder_error,
    print_table,
    seed_type,
    stop_on_signals,
)
from eddy_cli.evaluation_run import PolicyChoice, resolve_checked, run_condition
from eddy_cli.plant_options import add_plant_argument, add_plant_arguments, plant_kwargs
from eddy_gym.evaluation import MAX_SEED, MAX_TRIALS, evaluate
from eddy_gym.evaluation.run_folder import FolderNotEmptyError, RunFolder, check_output_folder, default_run_dir
from eddy_gym.tasks.trajectories import TRAJECTORIES

if TYPE_CHECKING:
    from baselines.first_compile import SplitCompile

__all__ = ["EVALUATE", "REPRODUCE", "BENCHMARK", "cmd_evaluate", "cmd_reproduce", "cmd_benchmark"]

REPRODUCE_MAX_TRIALS = 1000
"""``reproduce`` runs seven conditions: at most this many trials each."""


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Run ``--policy`` for ``--trials`` trials into ``--out``; print the trials and their mean."""
    check_range("--trials", args.trials, 1, MAX_TRIALS)
    check_range("--seed", args.seed, 0, MAX_SEED - args.trials)
    system = load_system(args.system)
    plant_system = _plant_calibration(args.plant_calibration, system)
    try:
        env_kwargs = plant_kwargs(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.out:  # refuse a bad --out before the notice and the compiling it announces
        try:
            check_output_folder(args.out, overwrite=args.overwrite)
        except (NotADirectoryError, FolderNotEmptyError) as exc:
            raise out_folder_error(exc) from None
    choice = PolicyChoice(args.policy, args.strategy, args.observer, args.start, args.tuning)
    with ExitStack() as stack:  # leaving it stops a compile helper, whatever happened
        split: SplitCompile | None = None
        if choice.pid_sqp and not kernels_cached():
            from baselines import first_compile  # the controller's kernels: not at startup
            from baselines.pid_sqp_policy import check_arguments

            try:  # refused now, not after the compiling that the policy's construction follows
                check_arguments(system, args.strategy, args.trajectory, args.observer, args.start)
            except ValueError as exc:
                raise CliError(str(exc)) from exc

            if first_compile.wanted():  # the allocation compiles in a second process meanwhile
                split = stack.enter_context(first_compile.SplitCompile(args.system, args.observer))
        compile_notice(split=split is not None and split.running)
        if split is not None:  # the filter and the env's kernels compile here while the helper compiles
            split.prepare(system, args.observer, also=lambda: _compile_env(plant_system, args.trajectory, env_kwargs))
        try:
            policy = resolve_checked(choice, system, args.trajectory, f"--policy {args.policy}")
        except ValueError as exc:
            raise CliError(str(exc)) from exc
        if split is not None:  # then the helper is waited for
            split.finish(policy)
    try:
        folder = RunFolder(args.out, overwrite=args.overwrite)
    except OSError as exc:
        raise out_folder_error(exc) from exc
    try:
        with stop_on_signals() as stop:
            ev, summary = run_condition(
                choice, policy, folder, plant_system, args.system, args.trajectory, args.trials, args.seed, env_kwargs,
                progress=not args.no_progress, stop=stop, figures=not args.no_figures,
                extra_config={"plant_calibration": args.plant_calibration} if args.plant_calibration else None,
            )  # fmt: skip
    except ValueError as exc:  # the inputs cannot run together (a start outside this workspace, ...)
        raise CliError(str(exc)) from exc
    out = folder.path
    if summary["trials"]:
        rows = [
            [
                t["seed"],
                f"lost at {t['lost_at_s']:.1f} s"
                if t["lost"]
                else "lost"
                if t["rmse_mm"] is None
                else fmt(t["rmse_mm"]),
                fmt(t.get("rmse_until_lost_mm")),
                t["switches"],
                f"{t['mean_power_A2']:.0f}",
            ]
            for t in summary["trials"]
        ]
        print_table(rows, ["seed", "RMSE (mm)", "RMSE until lost (mm)", "switches", "mean power (A^2)"])
    r, s, p = summary["rmse_mm"], summary["switches"], summary["mean_power_A2"]
    if r["mean"] is not None:
        print(
            f"mean RMSE {r['mean']:.3f} +- {r['std']:.3f} mm, switches {s['mean']:.1f}, power {p['mean']:.0f} A^2, "
            f"lost {summary['lost_trials']}/{len(summary['trials'])}; wrote {out}/summary.json"
        )
    else:
        print(
            f"no trial finished without losing the sample ({len(summary['trials'])} finished); wrote {out}/summary.json"
        )
    if not ev.complete:
        print(
            f"eddy-gym evaluate: interrupted: kept {len(ev.trials)} of {args.trials} trials in {out}", file=sys.stderr
        )
        return stop.exit_status
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Run every condition of the paper into ``--out`` and print the report."""
    from eddy_cli.reproduce import reproduce  # the controllers' compiled kernels: not at startup

    check_range("--trials", args.trials, 1, REPRODUCE_MAX_TRIALS)
    check_range("--seed", args.seed, 0, MAX_SEED - args.trials)
    try:
        out = check_output_folder(args.out, overwrite=args.overwrite) if args.out else default_run_dir()
    except (NotADirectoryError, FolderNotEmptyError) as exc:
        raise out_folder_error(exc) from None
    compile_notice()
    try:
        with stop_on_signals() as stop:
            report = reproduce(
                out, trials=args.trials, seed=args.seed, progress=not args.no_progress, plant=args.plant, stop=stop
            )
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(report)
    if stop():
        print(f"eddy-gym reproduce: interrupted: kept the finished conditions and trials in {out}", file=sys.stderr)
        return stop.exit_status
    return 0


def cmd_benchmark(args: argparse.Namespace) -> int:
    """Run every ``--policy`` on every ``--condition`` into ``--out``; print the cells' table."""
    try:
        settings = BenchmarkSettings.parse(
            args.policy, args.condition or ["nominal"], args.system, args.trajectory, args.trials, args.seed
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    compile_notice()
    argv = getattr(args, "argv", None)
    command = shlex.join(["eddy-gym", *argv]) if argv else None
    try:
        with stop_on_signals() as stop:
            outcome = run_benchmark(
                settings, args.out, resume=args.resume, overwrite=args.overwrite, progress=not args.no_progress,
                stop=stop, command=command,
            )  # fmt: skip
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    except OSError as exc:
        remedy = "choose another folder, pass --resume to finish the benchmark there, or --overwrite"
        raise out_folder_error(exc, remedy) from exc
    table = [
        [
            r["condition"],
            r["policy"],
            r["trials"],
            r["lost"],
            fmt(r["rmse_mm_mean"]) + f" [{fmt(r['rmse_mm_ci_low'])}, {fmt(r['rmse_mm_ci_high'])}]",
            fmt(r["rmse_mm_iqm"]),
        ]
        for r in outcome.rows
    ]
    print_table(table, ["condition", "policy", "trials", "lost", "RMSE mm, mean [95% CI]", "RMSE IQM (mm)"])
    print(f"wrote {outcome.out}/benchmark.csv, paired.csv, report.md and rmse.png")
    if args.record and outcome.complete:
        for model in record_model_results(outcome.out, settings):
            print(f"recorded the results in {model.with_suffix('.json')}")
    if not outcome.complete:
        print(
            f"eddy-gym benchmark: interrupted: kept {outcome.finished} of {outcome.expected} trials in "
            f"{outcome.out}; finish with the same command and --resume",
            file=sys.stderr,
        )
        return stop.exit_status
    return 0


def _compile_env(system: Any, trajectory: str, env_kwargs: dict[str, Any]) -> None:
    """Compile the env's kernels for this run (while the compile helper works on the allocation);
    arguments that cannot run together are left for the run itself to report."""
    from eddy_gym.envs.simulation import compile_kernels

    try:
        compile_kernels(system, trajectory=trajectory, **env_kwargs)
    except ValueError:
        pass


def _plant_calibration(path: str | None, system: Any) -> Any:
    """The calibration the plant's true field comes from (``--plant-calibration``; default the
    controller's ``system``), checked to drive the same coils in the same workspace."""
    if path is None:
        return system
    plant = load_system(path)
    if plant.n_coils != system.n_coils or not np.allclose(plant.workspace, system.workspace):
        raise CliError(
            f"--plant-calibration {path!r} has {plant.n_coils} coils and workspace "
            f"{np.round(np.asarray(plant.workspace) * 1e3, 3).tolist()} mm; allowed: the --system's "
            f"{system.n_coils} coils and {np.round(np.asarray(system.workspace) * 1e3, 3).tolist()} mm"
        )
    return plant


def _evaluate_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--system", default=default_of(evaluate, "system"), help="bundled name (5coil, 4coil) or mpem YAML path"
    )
    p.add_argument("--policy", default="pid-sqp", help=f"{', '.join(POLICY_NAMES)}, or a trained model path")
    p.add_argument(
        "--plant-calibration",
        default=None,
        help="mpem YAML the simulated plant's true field comes from (the controller keeps --system's): a "
        "twin of a rig trial, from eddy-gym identify --calibration-out",
    )
    p.add_argument(
        "--strategy", default=PolicyChoice.strategy, choices=STRATEGY_CHOICES, help="current reference (pid-sqp)"
    )
    p.add_argument(
        "--observer",
        default=PolicyChoice.observer,
        choices=OBSERVER_CHOICES,
        help="pid-sqp's observer: the paper's EKF, or force-scale (also estimates the force gain)",
    )
    p.add_argument(
        "--start",
        default=PolicyChoice.start,
        choices=START_CHOICES,
        help="pid-sqp's currents at an episode start (min-delta, min-power): the stiffest stable island "
        "(the paper's), or zero (the first allocation then finds a low-power solution)",
    )
    p.add_argument(
        "--tuning",
        default=PolicyChoice.tuning,
        choices=TUNING_CHOICES,
        help="pid-sqp's filter noise model and PID bandwidth: the paper's, or tuned (more camera and "
        "process noise, 0.55 Hz: tracks better under noisy cameras and a wrong force model)",
    )
    p.add_argument(
        "--trajectory", default=default_of(evaluate, "trajectory"), choices=sorted(TRAJECTORIES),
        help="reference trajectory",
    )  # fmt: skip
    p.add_argument(
        "--trials", type=int, default=default_of(evaluate, "trials"), help="number of trials (seeds SEED, SEED+1, ...)"
    )
    p.add_argument(
        "--seed", type=seed_type, default=default_of(evaluate, "seed"), help="seed of the first trial (>= 0)"
    )
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    add_plant_arguments(p, RANDOMIZE_CHOICES)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="no figures")
    p.set_defaults(run=cmd_evaluate)


def _reproduce_flags(p: argparse.ArgumentParser) -> None:
    from eddy_cli.reproduce import reproduce  # the controllers' compiled kernels: not at startup

    p.add_argument("--out", default=None, help="output folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    p.add_argument("--trials", type=int, default=default_of(reproduce, "trials"), help="trials per condition")
    p.add_argument(
        "--seed", type=seed_type, default=default_of(reproduce, "seed"), help="seed of the first trial (>= 0)"
    )
    add_plant_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_reproduce)


def _benchmark_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--policy",
        action="append",
        required=True,
        metavar="P",
        help=f"what evaluate's --policy takes ({', '.join(POLICY_NAMES)}, a model path), optionally with evaluate's "
        "policy flags after a colon: pid-sqp:observer=force-scale,strategy=min-power,start=zero; repeatable, "
        "the first is the baseline of the paired tests",
    )
    p.add_argument(
        "--condition",
        action="append",
        choices=tuple(CONDITIONS),
        default=None,
        help="nominal (no plant option), default (--randomize default), wide (--randomize wide) or rig "
        "(--plant rig); repeatable (default: nominal)",
    )
    p.add_argument("--system", default=BenchmarkSettings.system, help="bundled name (5coil, 4coil) or mpem YAML path")
    p.add_argument(
        "--trajectory", default=BenchmarkSettings.trajectory, choices=sorted(TRAJECTORIES), help="reference trajectory"
    )
    p.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help="trials per cell (seeds SEED, SEED+1, ...)")
    p.add_argument("--seed", type=seed_type, default=BenchmarkSettings.seed, help="seed of the first trial (>= 0)")
    p.add_argument("--out", default=None, help="benchmark folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--resume", action="store_true", help="finish the interrupted benchmark in --out (same settings)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out (not with --resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--record",
        action="store_true",
        help="write each trained model's per-trial results into its metadata (.json) when the benchmark completes",
    )
    p.set_defaults(run=cmd_benchmark)


EVALUATE = Command("evaluate", "run a policy on a trajectory for N trials (the paper's metrics)", _evaluate_flags)
REPRODUCE = Command(
    "reproduce", "every condition of the paper, tables and figures, our numbers beside the paper's", _reproduce_flags
)
BENCHMARK = Command(
    "benchmark",
    "policies x conditions on the same seeds: tables with confidence intervals and paired tests",
    _benchmark_flags,
    description="Run every --policy on every --condition, each cell exactly as eddy-gym evaluate runs it "
    "on seeds SEED..SEED+TRIALS-1, then write benchmark.csv, paired.csv (each policy against the first), "
    "report.md and rmse.png into --out.",
)
