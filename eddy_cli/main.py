"""``eddy-gym``: command-line entry point.

Millimetres at this edge (positions given and printed in mm), SI inside.
Bad input exits with status 2 and a one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

import eddy_gym
from eddy_gym.calibration import save_calibration
from eddy_gym.physics import sphere_alpha
from eddy_gym.trajectories import TRAJECTORIES

__all__ = ["main", "build_parser"]


# Choices for the help text, written here so that `eddy-gym --help` does not load the controllers
# or the compiled kernels; tests check they equal baselines.STRATEGIES and RANDOMIZATION_LEVELS.
STRATEGY_CHOICES = ("min-delta", "min-power", "reference")
RANDOMIZE_CHOICES = ("default", "wide")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none to show (None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def parse_vector(text: str, length: int | None, what: str) -> np.ndarray:
    """Parse ``"1,2,3"`` into floats, checking the count and finiteness."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise CliError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if length is not None and values.size != length:
        raise CliError(f"{what}: expected {length} values, got {values.size} in {text!r}")
    if not np.all(np.isfinite(values)):
        raise CliError(f"{what}: values must be finite, got {text!r}")
    return values


def _system(name: str) -> eddy_gym.CoilSystem:
    try:
        return eddy_gym.load_system(name)
    except (ValueError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from None


def cmd_info(args: argparse.Namespace) -> int:
    s = _system(args.system)
    print(f"{s.name}: {s.n_coils} coils, limit +-{s.current_limit:g} A (peak), {s.frequency:g} Hz")
    if s.workspace is not None:
        ws = s.workspace * 1e3
        print("workspace (mm): " + ", ".join(f"{a}[{lo:g}, {hi:g}]" for a, (lo, hi) in zip("xyz", ws)))
    for c in s.coils:
        for src in c.sources:
            p = ", ".join(f"{v * 1e3:8.2f}" for v in src.position)
            d = ", ".join(f"{v:6.3f}" for v in src.direction)
            print(
                f"  {c.name:>10} {src.name:>6}  position (mm) [{p}]  direction [{d}]  b1 {src.coefficient:.4e} T m^3/A"
            )
    return 0


def cmd_field(args: argparse.Namespace) -> int:
    s = _system(args.system)
    p = parse_vector(args.at, 3, "--at (mm)") * 1e-3
    i = parse_vector(args.currents, s.n_coils, "--currents (A)") if args.currents else np.zeros(s.n_coils)
    if np.any(np.abs(i) > s.current_limit):
        raise CliError(f"--currents: |I| must be <= {s.current_limit:g} A, got {args.currents!r}")
    alpha = float(sphere_alpha(args.radius * 1e-3, args.conductivity, s.frequency))
    b = s.field(p, i)
    g5 = s.gradient5(p, i)
    f = s.force(p, i, alpha)
    k = s.force_jacobian_position(p, i, alpha)
    print(f"at {np.round(p * 1e3, 3).tolist()} mm, currents {i.tolist()} A, alpha {alpha:.4f} A m^2/T")
    print(f"B (mT)           {np.array2string(b * 1e3, precision=4)}")
    print(f"G5 (mT/m)        {np.array2string(g5 * 1e3, precision=3)}")
    print(f"force (uN)       {np.array2string(f * 1e6, precision=3)}")
    print(f"stiffness eig (mN/m) {np.array2string(np.linalg.eigvalsh(k) * 1e3, precision=4)}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    s = _system(args.system)
    path = save_calibration(s, args.out, header="Written by eddy-gym export; mpem YAML format (SI units).")
    print(f"wrote {path}")
    return 0


def _print_table(rows: list[list[str]], header: list[str]) -> None:
    widths = [max(len(str(r[k])) for r in rows + [header]) for k in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths)))


def _fmt(x: float | None, digits: int = 3) -> str:
    return "lost" if x is None else f"{x:.{digits}f}"


def _compile_notice() -> None:
    """Say once that the first run compiles the simulation kernels (numba caches them on disk)."""
    cache = Path(__file__).resolve().parent.parent / "eddy_gym" / "envs" / "__pycache__"
    if not any(cache.glob("stages.step-*.nbi")):
        print("eddy-gym: compiling the simulation kernels (first run only, ~30 s)...", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[Callable[[], bool]]:
    """Turn Ctrl-C and SIGTERM into a flag the run polls between control updates, so an
    interrupt never lands inside compiled code; the previous handlers come back afterwards."""
    flag = threading.Event()

    def handler(signum: int, frame: object) -> None:
        flag.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag.is_set
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _check_range(name: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise CliError(f"{name} must be in [{low}, {high}], got {value}")


def cmd_evaluate(args: argparse.Namespace) -> int:
    from eddy_cli.policies import resolve_policy
    from eddy_gym.evaluation import MAX_TRIALS, Evaluation, evaluate
    from eddy_gym.run_folder import RunFolder

    _check_range("--trials", args.trials, 1, MAX_TRIALS)
    _check_range("--seed", args.seed, 0, 2**62)
    system = _system(args.system)
    try:
        policy = resolve_policy(args.policy, system, args.strategy, args.trajectory)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    try:
        folder = RunFolder(args.out, overwrite=args.overwrite)
    except OSError as exc:
        raise CliError(str(exc)) from None
    strategy = args.strategy if args.policy == "pid-sqp" else None
    env_kwargs = {"randomize": args.randomize} if args.randomize else {}
    folder.start(Evaluation(args.system, args.trajectory, args.policy, strategy, [], {"seed": args.seed}))
    _compile_notice()
    with _stop_on_signals() as stop:
        ev = evaluate(
            policy,
            system,
            args.trajectory,
            args.trials,
            args.seed,
            env_kwargs,
            policy_name=args.policy,
            strategy=strategy,
            progress=not args.no_progress,
            system_name=args.system,
            on_trial=folder.add,
            stop=stop,
            keep_telemetry=False,
        )
    summary = folder.finish(ev, figures=not args.no_figures)
    out = folder.path
    if summary["trials"]:
        rows = [
            [
                t["seed"],
                _fmt(t["rmse_mm"]) if not t["lost"] else f"lost at {t['lost_at_s']:.1f} s",
                "-" if t.get("rmse_until_lost_mm") is None else f"{t['rmse_until_lost_mm']:.3f}",
                t["switches"],
                f"{t['mean_power_A2']:.0f}",
            ]
            for t in summary["trials"]
        ]
        _print_table(rows, ["seed", "RMSE (mm)", "RMSE until lost (mm)", "switches", "mean power (A^2)"])
    r, s, p = summary["rmse_mm"], summary["switches"], summary["mean_power_A2"]
    print(
        f"mean RMSE {_fmt(r['mean'])} +- {_fmt(r['std'])} mm, switches {_fmt(s['mean'], 1)}, "
        f"power {_fmt(p['mean'], 0)} A^2, lost {summary['lost_trials']}/{len(summary['trials'])}; wrote {out}/summary.json"
    )
    if not ev.complete:
        print(
            f"eddy-gym evaluate: interrupted: kept {len(ev.trials)} of {args.trials} trials in {out}", file=sys.stderr
        )
        return 130
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from eddy_cli.reproduce import reproduce
    from eddy_gym.run_folder import default_run_dir

    _check_range("--trials", args.trials, 1, 1000)
    _check_range("--seed", args.seed, 0, 2**62)
    out = Path(args.out) if args.out else default_run_dir()
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise CliError(f"--out {out} exists and is not empty: choose another folder or pass --overwrite")
    _compile_notice()
    report = reproduce(out, trials=args.trials, seed=args.seed, progress=not args.no_progress)
    print(report)
    return 0


def cmd_islands(args: argparse.Namespace) -> int:
    from baselines import stable_islands

    s = _system(args.system)
    p = parse_vector(args.at, 3, "--at (mm)") * 1e-3
    if s.workspace is not None and (np.any(p < s.workspace[:, 0]) or np.any(p > s.workspace[:, 1])):
        raise CliError(f"--at: {args.at} mm is outside the workspace {np.round(s.workspace * 1e3, 1).tolist()} mm")
    alpha = float(sphere_alpha(args.radius * 1e-3, args.conductivity, s.frequency))
    islands = stable_islands(s, p, [0.0, 0.0, args.weight * 1e-6], alpha, n_starts=args.starts, seed=args.seed)
    rows = [
        [
            k + 1,
            " ".join(f"{c:7.1f}" for c in isl.currents),
            f"{isl.margin * 1e3:.2f}",
            " ".join(f"{e * 1e3:7.2f}" for e in isl.stiffness),
        ]
        for k, isl in enumerate(islands)
    ]
    print(
        f"{len(islands)} open-loop stable islands at {args.at} mm for a {args.weight:g} uN sample on {s.name} (I and -I are one island)"
    )
    _print_table(rows, ["#", "currents (A)", "margin (mN/m)", "stiffness eigenvalues (mN/m)"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eddy-gym", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"eddy-gym {eddy_gym.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="describe a coil system (bundled name or mpem YAML path)")
    p.add_argument("--system", default="5coil")
    p.set_defaults(run=cmd_info)

    p = sub.add_parser("field", help="field, gradient, force and stiffness at a point")
    p.add_argument("--system", default="5coil")
    p.add_argument("--at", default="0,0,25", help="position x,y,z (mm)")
    p.add_argument("--currents", default=None, help="coil currents I1,...,In (A, peak)")
    p.add_argument("--radius", type=float, default=10.0, help="sphere radius (mm)")
    p.add_argument("--conductivity", type=float, default=3.5e7, help="sphere conductivity (S/m)")
    p.set_defaults(run=cmd_field)

    p = sub.add_parser(
        "evaluate",
        help="run a policy on a trajectory for N trials (the paper's metrics)",
        formatter_class=_HelpFormatter,
    )
    p.add_argument("--system", default="5coil", help="bundled name (5coil, 4coil) or mpem YAML path")
    p.add_argument("--policy", default="pid-sqp", help="pid-sqp, open-loop, or a trained model path")
    p.add_argument("--strategy", default="min-delta", choices=STRATEGY_CHOICES, help="current reference (pid-sqp)")
    p.add_argument("--trajectory", default="cube", choices=sorted(TRAJECTORIES), help="reference trajectory")
    p.add_argument("--trials", type=int, default=5, help="number of trials (seeds SEED, SEED+1, ...)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial (>= 0)")
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    p.add_argument(
        "--randomize",
        nargs="?",
        const="default",
        default=None,
        choices=RANDOMIZE_CHOICES,
        help="domain randomization; a bare --randomize means 'default'",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="no figures")
    p.set_defaults(run=cmd_evaluate)

    p = sub.add_parser(
        "reproduce",
        help="every condition of the paper, tables and figures, our numbers beside the paper's",
        formatter_class=_HelpFormatter,
    )
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    p.add_argument("--trials", type=int, default=5, help="trials per condition")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial (>= 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_reproduce)

    p = sub.add_parser("islands", help="open-loop stable islands at a point, as a table")
    p.add_argument("--system", default="5coil")
    p.add_argument("--at", default="0,0,25", help="position x,y,z (mm)")
    p.add_argument("--weight", type=float, default=56.0, help="effective weight (uN)")
    p.add_argument("--radius", type=float, default=10.0, help="sphere radius (mm)")
    p.add_argument("--conductivity", type=float, default=3.5e7, help="S/m")
    p.add_argument("--starts", type=int, default=64, help="random starts of the search")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run=cmd_islands)

    p = sub.add_parser("export", help="write a coil system as an mpem YAML calibration")
    p.add_argument("system")
    p.add_argument("out")
    p.set_defaults(run=cmd_export)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except (CliError, ValueError, FileNotFoundError) as exc:
        print(f"eddy-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
