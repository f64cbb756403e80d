"""``eddy-gym info``, ``field``, ``islands`` and ``export``: a coil system and its physics at a point.

Positions are given and printed in millimetres, currents in A (peak).
"""

from __future__ import annotations

import argparse

import numpy as np

import eddy_gym
from eddy_cli.common import (
    CliError,
    Command,
    default_of,
    load_system,
    parse_vector,
    positive_float,
    print_table,
    seed_type,
    starts_type,
    terminal_safe,
)
from eddy_gym.calibration import save_calibration
from eddy_gym.physics import sphere_alpha
from eddy_gym.plant.sample import SphereSample

__all__ = ["INFO", "FIELD", "ISLANDS", "EXPORT", "cmd_info", "cmd_field", "cmd_islands", "cmd_export"]

SOURCE_CLEARANCE_MM = 1.0
"""``field`` refuses points closer than this to a dipole source (mm): its field is infinite there."""
_SAMPLE = SphereSample()
"""The nominal sample: the defaults of ``--radius``, ``--conductivity`` and ``--weight``."""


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
    """Print the system's coils, limit, frequency, workspace and every source."""
    s = load_system(args.system)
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
    """Print the field, gradient, force and stiffness at ``--at`` for ``--currents``."""
    s = load_system(args.system)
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
    """Write the system as an mpem YAML calibration."""
    s = load_system(args.system)
    path = save_calibration(s, args.out, header="Written by eddy-gym export; mpem YAML format (SI units).")
    print(f"wrote {path}")
    return 0


def cmd_islands(args: argparse.Namespace) -> int:
    """Print the open-loop stable islands at ``--at`` as a table."""
    from baselines import stable_islands  # the controllers' compiled kernels: not at startup

    s = load_system(args.system)
    p = parse_vector(args.at, 3, "--at (mm)") * 1e-3
    _check_sphere_inside(s, p, args.radius * 1e-3, args.at)
    _check_clear_of_sources(s, p, "--at")
    alpha = float(sphere_alpha(args.radius * 1e-3, args.conductivity, s.frequency))
    islands = stable_islands(
        s, p, [0.0, 0.0, args.weight * 1e-6], alpha, n_starts=args.starts, seed=args.seed, warm=False
    )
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
    print_table(rows, ["#", "currents (A)", "margin (mN/m)", "stiffness eigenvalues (mN/m)"])
    return 0


def _system_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", default="5coil")


def _info_flags(p: argparse.ArgumentParser) -> None:
    _system_flag(p)
    p.set_defaults(run=cmd_info)


def _field_flags(p: argparse.ArgumentParser) -> None:
    _system_flag(p)
    p.add_argument("--at", default="0,0,25", help="position x,y,z (mm)")
    p.add_argument("--currents", default=None, help="coil currents I1,...,In (A, peak)")
    p.add_argument("--radius", type=positive_float, default=_SAMPLE.radius * 1e3, help="sphere radius (mm)")
    p.add_argument(
        "--conductivity", type=positive_float, default=_SAMPLE.conductivity, help="sphere conductivity (S/m)"
    )
    p.set_defaults(run=cmd_field)


def _islands_flags(p: argparse.ArgumentParser) -> None:
    from baselines import stable_islands  # the controllers' compiled kernels: not at startup

    _system_flag(p)
    p.add_argument("--at", default="0,0,25", help="position x,y,z (mm)")
    p.add_argument("--weight", type=positive_float, default=_SAMPLE.weight * 1e6, help="effective weight (uN), > 0")
    p.add_argument(
        "--radius",
        type=positive_float,
        default=_SAMPLE.radius * 1e3,
        help="sphere radius (mm); --at must be this far inside",
    )
    p.add_argument("--conductivity", type=positive_float, default=_SAMPLE.conductivity, help="S/m")
    p.add_argument(
        "--starts", type=starts_type, default=default_of(stable_islands, "n_starts"),
        help="random starts of the search, >= 1",
    )  # fmt: skip
    p.add_argument("--seed", type=seed_type, default=default_of(stable_islands, "seed"), help="random seed, >= 0")
    p.set_defaults(run=cmd_islands)


def _export_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("system")
    p.add_argument("out")
    p.set_defaults(run=cmd_export)


INFO = Command("info", "describe a coil system (bundled name or mpem YAML path)", _info_flags)
FIELD = Command("field", "field, gradient, force and stiffness at a point", _field_flags)
ISLANDS = Command("islands", "open-loop stable islands at a point, as a table", _islands_flags)
EXPORT = Command("export", "write a coil system as an mpem YAML calibration", _export_flags)
