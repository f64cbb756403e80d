"""``eddy-gym train`` and ``eddy-gym export-policy``: the RL agents' commands."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_agent_commands"]

ALGO_CHOICES = ("ppo", "sac", "td3", "tqc", "recurrent-ppo")
ACTION_CHOICES = ("currents", "force", "residual")
ENV_CHOICES = ("EddySphere-5coil-v0", "EddySphere-4coil-v0")
EVAL_ALSO_CHOICES = ("none", "default", "wide")


def _cli_error() -> type[Exception]:
    from eddy_cli.main import CliError

    return CliError


def cmd_train(args: argparse.Namespace) -> int:
    CliError = _cli_error()
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.overwrite:
        raise CliError(f"--out {str(out)!r} exists and is not empty: pick another folder or pass --overwrite")
    try:
        from agents.train import train
    except ImportError as exc:
        raise CliError(f"training needs the 'rl' extra (pip install 'eddy-gym[rl]'): {exc}") from None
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
    v = meta["validation"]
    rmse = v["rmse_mm"]["mean"]
    print(
        f"done: {meta['training']['steps']} steps in {meta['training']['wall_s']:.0f} s; cube "
        f"({v['randomize'] or 'nominal'}, {v['seeds'][1] - v['seeds'][0] + 1} trials) RMSE "
        f"{'n/a' if rmse is None else f'{rmse:.3f}'} mm, lost {v['lost_trials']}; model: {out / 'model.zip'}"
    )
    return 0


def cmd_export_policy(args: argparse.Namespace) -> int:
    CliError = _cli_error()
    try:
        from agents.onnx_export import export_policy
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


def add_agent_commands(sub: Any) -> None:
    """Add ``train`` and ``export-policy`` to the ``eddy-gym`` subcommands."""
    from eddy_cli.main import seed_type, starts_type

    p = sub.add_parser("train", help="train an RL agent (Stable-Baselines3) and evaluate it on the cube")
    p.add_argument("--algo", default="ppo", choices=ALGO_CHOICES, help="algorithm")
    p.add_argument("--env", default="EddySphere-5coil-v0", choices=ENV_CHOICES, help="env id")
    p.add_argument(
        "--action", default=None, choices=ACTION_CHOICES,
        help="action level (default: the config's env_wrapper; without --config, residual)",
    )  # fmt: skip
    p.add_argument("--timesteps", type=starts_type, default=None, help="env steps (default: the config's n_timesteps)")
    p.add_argument("--seed", type=seed_type, default=0, help="training seed (< 100000)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    p.add_argument(
        "--config", default=None, help="rl-baselines3-zoo YAML (default: agents/hyperparams/ALGO-ACTION.yml)"
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config entry (repeatable)")
    p.add_argument(
        "--eval-every", type=seed_type, default=50_000, help="env steps between cube evaluations (0: end only)"
    )
    p.add_argument("--eval-trials", type=starts_type, default=5, help="cube trials per evaluation")
    p.add_argument(
        "--eval-also", action="append", choices=EVAL_ALSO_CHOICES, metavar="LEVEL",
        help="also validate under this randomization (none: the nominal plant; repeatable); the model selection "
        "then weighs every condition against the paper's controller",
    )  # fmt: skip
    p.add_argument(
        "--checkpoint-every", type=seed_type, default=100_000, help="env steps between checkpoints (0: none)"
    )
    p.add_argument("--threads", type=starts_type, default=1, help="torch threads")
    p.add_argument(
        "--imitate", type=seed_type, default=0, metavar="STEPS",
        help="env steps of an imitation warm start from the baseline controller before training (ppo; the "
        "currents level needs ekf_estimate; 0: none)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_train)

    p = sub.add_parser("export-policy", help="write a trained .zip model as ONNX (runs without torch)")
    p.add_argument("model", help="a model .zip with its .json beside it")
    p.add_argument("--out", default=None, help="the ONNX file (default: MODEL.onnx)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.set_defaults(run=cmd_export_policy)
