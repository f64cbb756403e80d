"""``eddy-gym train``, ``sweep`` and ``export-policy``: the RL agents' commands.

``train`` and ``sweep`` share their training flags (:func:`add_training_flags`); their defaults are
:func:`agents.train.train`'s and :class:`agents.sweep.SweepSettings`'s, read when the command's
parser is built (the agents import the controllers, torch and Ray: never at startup).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from eddy_cli.common import (
    EXIT_INTERRUPTED,
    CliError,
    Command,
    default_of,
    exit_missing_extra,
    fmt,
    missing_extra,
    out_folder_error,
    positive_float,
    seed_type,
    starts_type,
)
from eddy_gym.evaluation.run_folder import FolderNotEmptyError, check_output_folder

__all__ = [
    "TRAIN",
    "SWEEP",
    "EXPORT_POLICY",
    "ALGO_CHOICES",
    "ACTION_CHOICES",
    "ENV_CHOICES",
    "EVAL_ALSO_CHOICES",
    "SWEEP_SETTINGS",
    "add_training_flags",
]

# written here for the help text; a test checks they equal the agents' own
ALGO_CHOICES = ("ppo", "sac", "td3", "tqc", "recurrent-ppo")
ACTION_CHOICES = ("currents", "force", "residual")
ENV_CHOICES = ("EddySphere-5coil-v0", "EddySphere-4coil-v0")
EVAL_ALSO_CHOICES = ("none", "default", "wide")
ALGO_DEFAULT = "ppo"
"""``--algo`` when none is given (the library's ``train`` and ``SweepSettings`` always take one)."""
SWEEP_SETTINGS = (
    "algo", "action", "env", "seeds", "first_seed", "search", "samples", "timesteps", "config", "set",
    "eval_trials", "eval_every", "select", "cpus_per_trial", "threads", "imitate", "eval_also",
)  # fmt: skip
"""The flags (argument names) whose values a sweep keeps in its folder: ``--resume`` takes none of them."""


def add_training_flags(p: argparse.ArgumentParser, helps: dict[str, str], eval_every: int, train: Any) -> None:
    """Add the training flags ``train`` and ``sweep`` share, with each command's help text.

    :param helps: the help of each flag but ``--algo`` and ``--env``, by flag
    :param eval_every: ``--eval-every``'s default (a sweep validates at the end only)
    :param train: :func:`agents.train.train`, whose defaults the flags take
    """
    p.add_argument("--algo", default=ALGO_DEFAULT, choices=ALGO_CHOICES, help="algorithm")
    p.add_argument("--env", default=default_of(train, "env_id"), choices=ENV_CHOICES, help="env id")
    p.add_argument("--action", default=default_of(train, "action"), choices=ACTION_CHOICES, help=helps["--action"])
    p.add_argument("--timesteps", type=starts_type, default=default_of(train, "timesteps"), help=helps["--timesteps"])
    p.add_argument("--config", default=default_of(train, "config"), help=helps["--config"])
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help=helps["--set"])
    p.add_argument(
        "--eval-trials", type=starts_type, default=default_of(train, "eval_trials"), help=helps["--eval-trials"]
    )
    p.add_argument("--eval-every", type=seed_type, default=eval_every, help=helps["--eval-every"])
    p.add_argument(
        "--eval-also", action="append", choices=EVAL_ALSO_CHOICES, metavar="LEVEL", help=helps["--eval-also"]
    )
    p.add_argument("--threads", type=starts_type, default=default_of(train, "threads"), help=helps["--threads"])
    p.add_argument(
        "--imitate", type=seed_type, default=default_of(train, "imitation_steps"), metavar="STEPS",
        help=helps["--imitate"],
    )  # fmt: skip


def cmd_train(args: argparse.Namespace) -> int:
    """Train one agent into ``--out`` and print its cube validation."""
    out = Path(args.out)
    try:
        check_output_folder(out, overwrite=args.overwrite)
    except NotADirectoryError as exc:  # --overwrite replaces a folder's files, never a file
        raise out_folder_error(exc) from None
    except FolderNotEmptyError as exc:
        if not args.overwrite:
            raise out_folder_error(exc, remedy="pick another folder or pass --overwrite") from None
    try:
        from agents.train import train
    except ImportError as exc:
        raise CliError(missing_extra("training needs the 'rl' extra", "rl", exc)) from None
    command = ["eddy-gym", *args.argv] if getattr(args, "argv", None) else None
    try:
        meta = train(
            args.algo, args.env, args.action, args.timesteps, args.seed, out, args.config, args.set or (),
            eval_every=args.eval_every, eval_trials=args.eval_trials, eval_also=args.eval_also or (),
            checkpoint_every=args.checkpoint_every,
            progress=not args.no_progress, threads=args.threads, imitation_steps=args.imitate, command=command,
        )  # fmt: skip
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(done_line(meta, out))
    return 0


def done_line(meta: dict[str, Any], out: Path) -> str:
    """The last line of ``train``: steps (and their rounding to whole iterations), the validation beside
    the paper's controller's on the same trials, the model."""
    from agents.algorithms import steps_per_iteration
    from agents.validation import format_mm as _mm
    from agents.validation import format_return as _return
    from agents.validation import level_name

    training, v = meta["training"], meta["validation"]
    config = training["config"]
    steps, asked = int(training["steps"]), int(config["n_timesteps"])
    rounded = ""
    if steps != asked:
        per, what = steps_per_iteration(config["algo"], int(config["n_envs"]), config["hyperparams"])
        each = f": {per} steps each" if per is not None else ""
        rounded = f" ({asked} asked, rounded up to whole {what}{each})"
    condition = level_name(v["randomize"])
    trials = v["seeds"][1] - v["seeds"][0] + 1
    line = (
        f"done: {steps} steps{rounded} in {training['wall_s']:.0f} s; {v['trajectory']} [{condition}], "
        f"{trials} trials: RMSE {_mm(v['rmse_mm']['mean'])} mm, lost {v['lost_trials']}, return {_return(v.get('return'))}"
    )
    baseline = v.get("baseline", {}).get("conditions", {}).get(condition)
    if baseline is not None:
        line += (
            f" (paper's controller: {_mm(baseline['rmse_mm'])} mm, lost {baseline['lost']}, "
            f"return {_return(baseline['return'])})"
        )
    return f"{line}; model: {out / 'model.zip'}"


def cmd_export_policy(args: argparse.Namespace) -> int:
    """Write a trained ``.zip`` model as ONNX."""
    try:
        from agents.onnx_export import export_policy  # torch and onnx: not at startup
    except ImportError as exc:
        raise CliError(f"export needs the 'rl' extra (torch, onnx): {exc}") from None
    out = Path(args.out) if args.out else Path(args.model).with_suffix(".onnx")
    if out.exists() and not args.overwrite:
        raise CliError(f"--out {str(out)!r} exists: pass --overwrite to replace it")
    try:
        meta = export_policy(args.model, out)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(f"wrote {out} ({meta['algorithm']}, {meta['action_level']} level, {meta['system']})")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run (or resume) a sweep on Ray Tune into ``--out``; print its trials and the best one."""
    from agents.sweep import SweepSettings, best_row, sweep  # Ray: not at startup

    if not args.resume and (args.action is None or args.seeds is None):
        raise CliError("--action and --seeds are required (unless --resume, which reads them from the sweep)")
    if args.resume:
        given = [dest for dest in SWEEP_SETTINGS if getattr(args, dest) != args.sweep_defaults[dest]]
        if given:
            raise CliError(
                "--resume runs the sweep with the settings it was started with (DIR/tune/sweep.json); "
                f"drop --{given[0].replace('_', '-')}"
            )
    settings = SweepSettings(
        algo=args.algo, action=args.action, env_id=args.env, timesteps=args.timesteps, config=args.config,
        overrides=list(args.set or ()), eval_trials=args.eval_trials, eval_every=args.eval_every, threads=args.threads,
        select=args.select, imitation_steps=args.imitate, eval_also=list(args.eval_also or ()),
    )  # fmt: skip
    try:
        outcome = sweep(
            settings, args.seeds or 1, args.out, search=args.search, samples=args.samples, seed_start=args.first_seed,
            address=args.address, cpus_per_trial=args.cpus_per_trial, max_concurrent=args.max_concurrent,
            resume=args.resume, verbose=0 if args.quiet else 1,
        )  # fmt: skip
    except (NotADirectoryError, FolderNotEmptyError) as exc:
        raise out_folder_error(exc, remedy="pick another folder, or --resume the sweep in it") from None
    except ValueError as exc:
        text = str(exc).splitlines()[0] if str(exc) else repr(exc)
        # the library names its keywords; at this edge they are flags
        text = text.replace("resume: ", "--resume: ", 1).replace("cpus_per_trial ", "--cpus-per-trial ", 1)
        raise CliError(text) from exc
    rows = outcome.rows
    failed = [r for r in rows if r["status"] == "ERROR"]
    unfinished = outcome.missing
    print(
        f"{outcome.expected} trials: {outcome.expected - len(failed) - unfinished} finished, {len(failed)} failed, "
        f"{unfinished} not finished; results: {args.out}/results.csv"
    )
    for r in failed:
        print(f"  trial {r['trial']} (seed {'?' if r['seed'] is None else r['seed']}) failed: {r['error']}")
    best = best_row(rows)
    if best is None:
        print("no trial finished: no best model")
        return EXIT_INTERRUPTED if unfinished else 1
    print(
        f"best: trial {best['trial']} (seed {best['seed']}), cube RMSE {fmt(best['rmse_mm'])} mm, "
        f"lost {best['lost']}/{best['trials']}"
        + ("" if best.get("lost_total") is None else f" ({best['lost_total']} over all validation conditions)")
        + f", score {best['score']:.4g}"
    )
    if unfinished:
        print(f"interrupted: finish the sweep with eddy-gym sweep --resume --out {args.out}")
        return EXIT_INTERRUPTED
    return 0


def _train_flags(p: argparse.ArgumentParser) -> None:
    try:
        from agents.train import train
    except ImportError as exc:
        exit_missing_extra(p, "training needs the 'rl' extra", "rl", exc)
    helps = {
        "--action": "action level (default: the config's env_wrapper; without --config, residual)",
        "--timesteps": (
            "env steps (default: the config's n_timesteps); training stops only between iterations, so the "
            "run takes N rounded up to whole iterations: PPO rollouts of n_steps x n_envs (4096 with the "
            "shipped configs), off-policy train_freq x n_envs; the last line says where it rounded"
        ),
        "--config": "rl-baselines3-zoo YAML (default: agents/hyperparams/ALGO-ACTION.yml)",
        "--set": "override a config entry (repeatable)",
        "--eval-trials": "cube trials per evaluation",
        "--eval-every": "env steps between cube evaluations (0: end only)",
        "--eval-also": "also validate under this randomization (none: the nominal plant; repeatable); the model "
        "selection then weighs every condition against the paper's controller",
        "--threads": "torch threads",
        "--imitate": "env steps of an imitation warm start from the baseline controller before training (ppo; the "
        "currents level needs ekf_estimate; 0: none)",
    }
    add_training_flags(p, helps, default_of(train, "eval_every"), train)
    p.add_argument("--seed", type=seed_type, default=default_of(train, "seed"), help="training seed (< 100000)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    p.add_argument(
        "--checkpoint-every", type=seed_type, default=default_of(train, "checkpoint_every"),
        help="env steps between checkpoints (0: none)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_train)


def _sweep_flags(p: argparse.ArgumentParser) -> None:
    try:
        from agents.sweep import SELECT, SweepSettings, sweep
        from agents.train import train
    except ImportError as exc:
        exit_missing_extra(p, "sweeps need the 'distributed' extra", "distributed", exc)
    helps = {
        "--action": "action level (required unless --resume)",
        "--timesteps": "env steps per trial (default: the config's), rounded up to whole iterations as train does",
        "--config": "rl-baselines3-zoo YAML (default: the shipped one)",
        "--set": "fix a config entry in every trial",
        "--eval-trials": "cube trials of each trial's evaluation",
        "--eval-every": "env steps between evaluations (0: end only)",
        "--eval-also": "each trial also validates under this randomization (as eddy-gym train --eval-also; repeatable)",
        "--threads": "torch threads per trial",
        "--imitate": "each trial's imitation warm start (env steps, as eddy-gym train --imitate; 0: none)",
    }
    add_training_flags(p, helps, SweepSettings.eval_every, train)
    p.add_argument(
        "--seeds", type=starts_type, default=None, help="training seeds per configuration (required unless --resume)"
    )
    p.add_argument(
        "--first-seed", type=seed_type, default=default_of(sweep, "seed_start"), help="the first training seed"
    )
    p.add_argument(
        "--search", default=default_of(sweep, "search"), help="search-space YAML (config keys -> distributions)"
    )
    p.add_argument(
        "--samples", type=starts_type, default=default_of(sweep, "samples"),
        help="configurations Optuna suggests (with --search)",
    )  # fmt: skip
    p.add_argument(
        "--select", default=SweepSettings.select, choices=SELECT,
        help="the model each trial keeps and reports: the last, or its best periodic evaluation (--eval-every)",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="sweep folder")
    p.add_argument(
        "--resume", action="store_true", help="finish the interrupted sweep in --out (its settings are read from there)"
    )
    p.add_argument(
        "--address", default=default_of(sweep, "address"),
        help="Ray cluster (ray://HOST:10001 or auto; default: local Ray)",
    )  # fmt: skip
    p.add_argument(
        "--cpus-per-trial", type=positive_float, default=default_of(sweep, "cpus_per_trial"), help="Ray CPUs per trial"
    )
    p.add_argument(
        "--max-concurrent", type=starts_type, default=default_of(sweep, "max_concurrent"),
        help="trials at once (default: CPUs allow)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no Tune progress table")
    p.set_defaults(run=cmd_sweep, sweep_defaults={dest: p.get_default(dest) for dest in SWEEP_SETTINGS})


def _export_policy_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="a model .zip with its .json beside it")
    p.add_argument("--out", default=None, help="the ONNX file (default: MODEL.onnx)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.set_defaults(run=cmd_export_policy)


TRAIN = Command("train", "train an RL agent (Stable-Baselines3) and evaluate it on the cube", _train_flags)
EXPORT_POLICY = Command(
    "export-policy", "write a trained .zip model as ONNX (runs without torch)", _export_policy_flags
)
SWEEP = Command("sweep", "train many seeds (and search hyperparameters) on Ray Tune", _sweep_flags)
