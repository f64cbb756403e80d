"""``eddy-gym``: command-line entry point.

Millimetres at this edge (positions given and printed in mm), SI inside.
Bad input exits with status 2 and a one-line message, never a traceback; Ctrl-C exits
130 with one line; a closed pipe (``eddy-gym info | head -1``) exits 141 quietly.
``eddy-gym --debug ...`` re-raises instead, and an error that is not a user error
(a bug) keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

import eddy_gym
from eddy_cli.plant_options import add_plant_argument, add_plant_arguments, plant_kwargs
from eddy_gym.calibration import save_calibration
from eddy_gym.physics import sphere_alpha
from eddy_gym.plant.sample import SphereSample
from eddy_gym.tasks.trajectories import TRAJECTORIES

__all__ = ["main", "build_parser"]


# Choices for the help text, written here so that `eddy-gym --help` does not load the controllers
# or the compiled kernels; tests check they equal baselines.STRATEGIES and RANDOMIZATION_LEVELS.
STRATEGY_CHOICES = ("min-delta", "min-power", "reference")
OBSERVER_CHOICES = ("paper", "force-scale")
START_CHOICES = ("island", "zero")
RANDOMIZE_CHOICES = ("default", "wide")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none to show (None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """Argument errors on one line (``eddy-gym evaluate: error: ...; see --help``), exit status 2;
    every command's help shows its defaults."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str):  # type: ignore[override]
        print(f"{self.prog}: error: {terminal_safe(message)} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


EXIT_USAGE = 2
"""Bad input: arguments, files, paths (one line on stderr)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C (128 + SIGINT), as a shell reports it."""
EXIT_BROKEN_PIPE = 141
"""The reader of stdout went away (128 + SIGPIPE), as a shell reports a process killed by SIGPIPE."""
SOURCE_CLEARANCE_MM = 1.0
"""``field`` refuses points closer than this to a dipole source (mm): its field is infinite there."""


def terminal_safe(text: object) -> str:
    """``str(text)`` with control and other non-printable characters escaped (``\\x1b``), never raw."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))


def describe_os_error(exc: OSError) -> str:
    """One line for an ``OSError``: what went wrong and the path(s), e.g. ``Is a directory: 'runs'``."""
    if exc.strerror and exc.filename is not None:
        names = repr(str(exc.filename)) + (f" -> {str(exc.filename2)!r}" if exc.filename2 is not None else "")
        return f"{exc.strerror}: {names}"
    return str(exc)


def _typed(convert: Callable[[str], float], check: Callable[[float], bool], allowed: str) -> Callable[[str], float]:
    """An argparse ``type=``: ``convert`` the text, then refuse it unless ``check`` holds."""

    def parse(text: str) -> float:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {allowed}, got {text!r}") from None
        if not check(value):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return value

    parse.__name__ = allowed  # argparse names the type in some messages
    return parse


seed_type = _typed(int, lambda v: v >= 0, "an integer >= 0")
"""Random seeds: integers >= 0 (numpy refuses negative ones)."""
starts_type = _typed(int, lambda v: v >= 1, "an integer >= 1")
positive_float = _typed(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")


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
    """Load a bundled system or a calibration file; its validation errors become :class:`CliError`."""
    try:
        return eddy_gym.load_system(name)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(describe_os_error(exc)) from None


def _check_clear_of_sources(s: eddy_gym.CoilSystem, p: np.ndarray, what: str) -> None:
    """Refuse a point ``p`` (m) within :data:`SOURCE_CLEARANCE_MM` of any source (offset included)."""
    coils = list(s.coils) + ([s.offset] if s.offset is not None else [])
    for c in coils:
        for src in c.sources:
            if np.linalg.norm(p - src.position) * 1e3 < SOURCE_CLEARANCE_MM:
                at = ", ".join(f"{v * 1e3:g}" for v in src.position)
                raise CliError(
                    f"{what}: cannot evaluate within {SOURCE_CLEARANCE_MM:g} mm of source {c.name}.{src.name} "
                    f"at ({at}) mm: the field of a point dipole is infinite at its position"
                )


def _check_sphere_inside(s: eddy_gym.CoilSystem, p: np.ndarray, radius: float, text: str) -> None:
    """Refuse a sphere centre ``p`` (m) less than ``radius`` (m) inside the workspace box (if known)."""
    if s.workspace is None:
        return
    ws = s.workspace
    if np.any(p < ws[:, 0] + radius) or np.any(p > ws[:, 1] - radius):
        where = "outside" if np.any(p < ws[:, 0]) or np.any(p > ws[:, 1]) else "too close to a face of"
        raise CliError(
            f"--at: {text} mm is {where} the workspace {np.round(ws * 1e3, 1).tolist()} mm; the sphere centre "
            f"must be at least one sphere radius ({radius * 1e3:g} mm) inside the workspace"
        )


def cmd_info(args: argparse.Namespace) -> int:
    s = _system(args.system)
    print(f"{terminal_safe(s.name)}: {s.n_coils} coils, limit +-{s.current_limit:g} A (peak), {s.frequency:g} Hz")
    if s.workspace is not None:
        ws = s.workspace * 1e3
        print("workspace (mm): " + ", ".join(f"{a}[{lo:g}, {hi:g}]" for a, (lo, hi) in zip("xyz", ws)))
    for c in s.coils:
        for src in c.sources:
            p = ", ".join(f"{v * 1e3:8.2f}" for v in src.position)
            d = ", ".join(f"{v:6.3f}" for v in src.direction)
            print(
                f"  {terminal_safe(c.name):>10} {terminal_safe(src.name):>6}  position (mm) [{p}]  direction [{d}]"
                f"  b1 {src.coefficient:.4e} T m^3/A"
            )
    return 0


def cmd_field(args: argparse.Namespace) -> int:
    s = _system(args.system)
    p = parse_vector(args.at, 3, "--at (mm)") * 1e-3
    _check_clear_of_sources(s, p, "--at")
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


def _compile_notice(cache: Path | None = None) -> bool:
    """Say once that the first run compiles the simulation kernels (numba caches them on disk, in
    ``NUMBA_CACHE_DIR`` if set, else beside the code); returns whether it said so."""
    if cache is None:
        from eddy_gym.envs import stages

        root = os.environ.get("NUMBA_CACHE_DIR")
        cache = Path(root) if root else Path(stages.__file__).resolve().parent / "__pycache__"
    if any(cache.rglob("stages.step-*.nbi")):
        return False
    print(
        "eddy-gym: compiling the simulation and controller kernels (first run only, about a minute)...",
        file=sys.stderr,
        flush=True,
    )
    return True


class _StopFlag:
    """Set by Ctrl-C (SIGINT) or SIGTERM; remembers which, for the exit status (128 + signal)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_status(self) -> int:
        return 128 + (self.signum or signal.SIGINT)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[_StopFlag]:
    """Turn Ctrl-C and SIGTERM into a flag the run polls between control updates, so an
    interrupt never lands inside compiled code; the previous handlers come back afterwards."""
    flag = _StopFlag()

    def handler(signum: int, frame: object) -> None:
        flag.signum = signum

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _check_range(name: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise CliError(f"{name} must be in [{low}, {high}], got {value}")


def cmd_evaluate(args: argparse.Namespace) -> int:
    from eddy_cli.evaluation_run import PolicyChoice, resolve_checked, run_condition
    from eddy_gym.evaluation import MAX_SEED, MAX_TRIALS
    from eddy_gym.evaluation.run_folder import RunFolder

    _check_range("--trials", args.trials, 1, MAX_TRIALS)
    _check_range("--seed", args.seed, 0, MAX_SEED - args.trials)
    system = _system(args.system)
    try:
        env_kwargs = plant_kwargs(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    _compile_notice()
    choice = PolicyChoice(args.policy, args.strategy, args.observer, args.start)
    try:
        policy = resolve_checked(choice, system, args.trajectory, f"--policy {args.policy}")
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    try:
        folder = RunFolder(args.out, overwrite=args.overwrite)
    except OSError as exc:
        raise CliError(describe_os_error(exc)) from exc
    try:
        with _stop_on_signals() as stop:
            ev, summary = run_condition(
                choice,
                policy,
                folder,
                system,
                args.system,
                args.trajectory,
                args.trials,
                args.seed,
                env_kwargs,
                progress=not args.no_progress,
                stop=stop,
                figures=not args.no_figures,
            )
    except ValueError as exc:  # the inputs cannot run together (a start outside this workspace, ...)
        raise CliError(str(exc)) from exc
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
    from eddy_cli.reproduce import reproduce
    from eddy_gym.evaluation import MAX_SEED
    from eddy_gym.evaluation.run_folder import default_run_dir

    _check_range("--trials", args.trials, 1, 1000)
    _check_range("--seed", args.seed, 0, MAX_SEED - args.trials)
    out = Path(args.out) if args.out else default_run_dir()
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise CliError(f"--out {out} exists and is not empty: choose another folder or pass --overwrite")
    _compile_notice()
    try:
        with _stop_on_signals() as stop:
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


def cmd_islands(args: argparse.Namespace) -> int:
    from baselines import stable_islands

    s = _system(args.system)
    p = parse_vector(args.at, 3, "--at (mm)") * 1e-3
    _check_sphere_inside(s, p, args.radius * 1e-3, args.at)
    _check_clear_of_sources(s, p, "--at")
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
        f"{len(islands)} open-loop stable islands at {args.at} mm for a {args.weight:g} uN sample on "
        f"{terminal_safe(s.name)} (I and -I are one island)"
    )
    _print_table(rows, ["#", "currents (A)", "margin (mN/m)", "stiffness eigenvalues (mN/m)"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="eddy-gym",
        description="eddy-gym: the eddy-current manipulation testbed (positions in mm at this interface, SI inside)",
    )
    parser.add_argument("--version", action="version", version=f"eddy-gym {eddy_gym.__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the full traceback of any error instead of one line (before the command)",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="describe a coil system (bundled name or mpem YAML path)")
    p.add_argument("--system", default="5coil")
    p.set_defaults(run=cmd_info)

    p = sub.add_parser("field", help="field, gradient, force and stiffness at a point")
    p.add_argument("--system", default="5coil")
    p.add_argument("--at", default="0,0,25", help="position x,y,z (mm)")
    p.add_argument("--currents", default=None, help="coil currents I1,...,In (A, peak)")
    p.add_argument("--radius", type=positive_float, default=10.0, help="sphere radius (mm)")
    p.add_argument("--conductivity", type=positive_float, default=3.5e7, help="sphere conductivity (S/m)")
    p.set_defaults(run=cmd_field)

    p = sub.add_parser(
        "evaluate",
        help="run a policy on a trajectory for N trials (the paper's metrics)",
    )
    p.add_argument("--system", default="5coil", help="bundled name (5coil, 4coil) or mpem YAML path")
    p.add_argument("--policy", default="pid-sqp", help="pid-sqp, open-loop, or a trained model path")
    p.add_argument("--strategy", default="min-delta", choices=STRATEGY_CHOICES, help="current reference (pid-sqp)")
    p.add_argument(
        "--observer",
        default="paper",
        choices=OBSERVER_CHOICES,
        help="pid-sqp's observer: the paper's EKF, or force-scale (also estimates the force gain)",
    )
    p.add_argument(
        "--start",
        default="island",
        choices=START_CHOICES,
        help="pid-sqp's currents at an episode start (min-delta, min-power): the stiffest stable island "
        "(the paper's), or zero (the first allocation then finds a low-power solution)",
    )
    p.add_argument("--trajectory", default="cube", choices=sorted(TRAJECTORIES), help="reference trajectory")
    p.add_argument("--trials", type=int, default=5, help="number of trials (seeds SEED, SEED+1, ...)")
    p.add_argument("--seed", type=seed_type, default=0, help="seed of the first trial (>= 0)")
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    add_plant_arguments(p, RANDOMIZE_CHOICES)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="no figures")
    p.set_defaults(run=cmd_evaluate)

    p = sub.add_parser(
        "reproduce",
        help="every condition of the paper, tables and figures, our numbers beside the paper's",
    )
    p.add_argument("--out", default=None, help="output folder (default: a new runs/<time>-<suffix>)")
    p.add_argument("--overwrite", action="store_true", help="allow an existing non-empty --out")
    p.add_argument("--trials", type=int, default=5, help="trials per condition")
    p.add_argument("--seed", type=seed_type, default=0, help="seed of the first trial (>= 0)")
    add_plant_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_reproduce)

    p = sub.add_parser("islands", help="open-loop stable islands at a point, as a table")
    p.add_argument("--system", default="5coil")
    p.add_argument("--at", default="0,0,25", help="position x,y,z (mm)")
    p.add_argument(
        "--weight", type=positive_float, default=SphereSample().weight * 1e6, help="effective weight (uN), > 0"
    )
    p.add_argument(
        "--radius", type=positive_float, default=10.0, help="sphere radius (mm); --at must be this far inside"
    )
    p.add_argument("--conductivity", type=positive_float, default=3.5e7, help="S/m")
    p.add_argument("--starts", type=starts_type, default=64, help="random starts of the search, >= 1")
    p.add_argument("--seed", type=seed_type, default=0, help="random seed, >= 0")
    p.set_defaults(run=cmd_islands)

    p = sub.add_parser("export", help="write a coil system as an mpem YAML calibration")
    p.add_argument("system")
    p.add_argument("out")
    p.set_defaults(run=cmd_export)

    from eddy_cli.agents_commands import add_agent_commands

    add_agent_commands(sub)
    from eddy_cli.hardware_commands import add_hardware_commands

    add_hardware_commands(sub)
    from eddy_cli.identify_command import add_identify_command

    add_identify_command(sub)
    from eddy_cli.sweep_command import add_sweep_command

    add_sweep_command(sub)
    from eddy_cli.benchmark import add_benchmark_command

    add_benchmark_command(sub)
    return parser


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at devnull so the flush at exit cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured): nothing left to flush
        pass


def _run(args: argparse.Namespace) -> int:
    """Run the command and flush stdout, so a broken pipe surfaces here rather than at exit."""
    run: Callable[[argparse.Namespace], int] = args.run
    code = run(args)
    sys.stdout.flush()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """The ``eddy-gym`` command; returns the exit status.

    0: done; 2: bad input (one line on stderr); 130: interrupted (Ctrl-C); 141: stdout closed
    by its reader. ``--debug`` re-raises every error instead. Exceptions that are not user
    errors (bugs) propagate with their traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as typed, for run records
    prefix = f"eddy-gym {args.command}"
    try:
        return _run(args)
    except BrokenPipeError:
        if args.debug:
            raise
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prefix}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (CliError, OSError) as exc:
        if args.debug:
            raise
        message = describe_os_error(exc) if isinstance(exc, OSError) else str(exc)
        print(f"{prefix}: error: {terminal_safe(message)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
