"""``eddy-gym sweep``: training seeds and hyperparameter searches on Ray Tune (``[distributed]`` extra)."""

from __future__ import annotations

import argparse
import math
from typing import Any

__all__ = ["add_sweep_command"]


def _fmt(value: Any, digits: int = 3) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


SWEEP_FLAGS = (
    ("--algo", "algo", "ppo"), ("--action", "action", None), ("--env", "env", "EddySphere-5coil-v0"),
    ("--seeds", "seeds", None), ("--first-seed", "first_seed", 0), ("--search", "search", None),
    ("--samples", "samples", 1), ("--timesteps", "timesteps", None), ("--config", "config", None),
    ("--set", "set", None), ("--eval-trials", "eval_trials", 5), ("--eval-every", "eval_every", 0),
    ("--select", "select", "final"), ("--cpus-per-trial", "cpus_per_trial", 1.0), ("--threads", "threads", 1),
    ("--imitate", "imitate", 0), ("--eval-also", "eval_also", None),
)  # fmt: skip
"""(flag, argument, default) of the settings a sweep keeps: --resume takes none of them."""


def cmd_sweep(args: argparse.Namespace) -> int:
    from eddy_cli.main import EXIT_INTERRUPTED, CliError

    try:
        from agents.sweep import SweepSettings, best_row, sweep
    except ImportError as exc:
        raise CliError(f"sweeps need the 'distributed' extra (pip install 'eddy-gym[distributed]'): {exc}") from None
    if not args.resume and (args.action is None or args.seeds is None):
        raise CliError("--action and --seeds are required (unless --resume, which reads them from the sweep)")
    if args.resume:
        given = [flag for flag, dest, default in SWEEP_FLAGS if getattr(args, dest) != default]
        if given:
            raise CliError(
                f"--resume runs the sweep with the settings it was started with (DIR/tune/sweep.json); drop {given[0]}"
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
    except ValueError as exc:
        raise CliError(str(exc).splitlines()[0] if str(exc) else repr(exc)) from exc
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
        f"best: trial {best['trial']} (seed {best['seed']}), cube RMSE {_fmt(best['rmse_mm'])} mm, "
        f"lost {best['lost']}/{best['trials']}"
        + ("" if best.get("lost_total") is None else f" ({best['lost_total']} over all validation conditions)")
        + f", score {best['score']:.4g}"
    )
    if unfinished:
        print(f"interrupted: finish the sweep with eddy-gym sweep --resume --out {args.out}")
        return EXIT_INTERRUPTED
    return 0


def add_sweep_command(sub: Any) -> None:
    """Add ``sweep`` to the ``eddy-gym`` subcommands."""
    from eddy_cli.agents_commands import ACTION_CHOICES, ALGO_CHOICES, ENV_CHOICES, EVAL_ALSO_CHOICES
    from eddy_cli.main import positive_float, seed_type, starts_type

    p = sub.add_parser("sweep", help="train many seeds (and search hyperparameters) on Ray Tune")
    p.add_argument("--algo", default="ppo", choices=ALGO_CHOICES, help="algorithm")
    p.add_argument("--action", default=None, choices=ACTION_CHOICES, help="action level (required unless --resume)")
    p.add_argument("--env", default="EddySphere-5coil-v0", choices=ENV_CHOICES, help="env id")
    p.add_argument(
        "--seeds", type=starts_type, default=None, help="training seeds per configuration (required unless --resume)"
    )
    p.add_argument("--first-seed", type=seed_type, default=0, help="the first training seed")
    p.add_argument("--search", default=None, help="search-space YAML (config keys -> distributions)")
    p.add_argument("--samples", type=starts_type, default=1, help="configurations Optuna suggests (with --search)")
    p.add_argument("--timesteps", type=starts_type, default=None, help="env steps per trial (default: the config's)")
    p.add_argument("--config", default=None, help="rl-baselines3-zoo YAML (default: the shipped one)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="fix a config entry in every trial")
    p.add_argument("--eval-trials", type=starts_type, default=5, help="cube trials of each trial's evaluation")
    p.add_argument("--eval-every", type=seed_type, default=0, help="env steps between evaluations (0: end only)")
    p.add_argument(
        "--select", default="final", choices=("final", "best"),
        help="the model each trial keeps and reports: the last, or its best periodic evaluation (--eval-every)",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="sweep folder")
    p.add_argument(
        "--resume", action="store_true", help="finish the interrupted sweep in --out (its settings are read from there)"
    )
    p.add_argument("--address", default=None, help="Ray cluster (ray://HOST:10001 or auto; default: local Ray)")
    p.add_argument("--cpus-per-trial", type=positive_float, default=1.0, help="Ray CPUs per trial")
    p.add_argument("--threads", type=starts_type, default=1, help="torch threads per trial")
    p.add_argument(
        "--imitate", type=seed_type, default=0, metavar="STEPS",
        help="each trial's imitation warm start (env steps, as eddy-gym train --imitate; 0: none)",
    )  # fmt: skip
    p.add_argument(
        "--eval-also", action="append", choices=EVAL_ALSO_CHOICES, metavar="LEVEL",
        help="each trial also validates under this randomization (as eddy-gym train --eval-also; repeatable)",
    )  # fmt: skip
    p.add_argument("--max-concurrent", type=starts_type, default=None, help="trials at once (default: CPUs allow)")
    p.add_argument("--quiet", action="store_true", help="no Tune progress table")
    p.set_defaults(run=cmd_sweep)
