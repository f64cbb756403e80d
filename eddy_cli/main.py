"""``eddy-gym``: command-line entry point.

Millimetres at this edge (positions given and printed in mm), SI inside.
Bad input exits with status 2 and a one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

import numpy as np

import eddy_gym
from eddy_gym.calibration import save_calibration
from eddy_gym.physics import sphere_alpha

__all__ = ["main", "build_parser"]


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
    except CliError as exc:
        print(f"eddy-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
