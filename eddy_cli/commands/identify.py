"""``eddy-gym identify``: fit the plant parameters to trials' telemetry (:mod:`eddy_gym.identification`).

Reads only what a rig records (the ``true_*`` columns of a simulated trial are ignored) and
writes ``{"force_scale", "weight_N", "drag_scale", "lag_s", "latency_s"}``, each
``{"value", "std"}`` in SI units, plus a ``fit`` record, atomically; ``--plant-file`` reads it.
A file the fit cannot use exits 2 with one line.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from eddy_cli.common import CliError, Command, default_of, load_system

__all__ = ["IDENTIFY", "cmd_identify", "LATENCY_CHOICES"]

LATENCY_CHOICES = ("auto", "column", "fit")


def cmd_identify(args: argparse.Namespace) -> int:
    """Fit the plant parameters to each ``telemetry`` file, pool them, and write them to ``--out``."""
    from eddy_gym.calibration import save_calibration
    from eddy_gym.identification import identify_files, write_parameters  # the simulation: not at startup

    out = Path(args.out)
    if out.is_dir():
        raise CliError(f"--out {str(out)!r} is a folder; allowed: a JSON file path")
    if out.exists() and not args.overwrite:
        raise CliError(f"--out {str(out)!r} exists: pass --overwrite to replace it")
    if args.calibration_out:  # refused before the fit, not after
        target = Path(args.calibration_out)
        if len(args.telemetry) != 1:
            raise CliError(f"--calibration-out takes one telemetry file, got {len(args.telemetry)}")
        if target.exists() and not args.overwrite:
            raise CliError(f"--calibration-out {str(target)!r} exists: pass --overwrite to replace it")
    system = load_system(args.system)
    start = time.perf_counter()
    try:
        ident = identify_files(
            args.telemetry, system, latency=args.latency, system_name=args.system, calibration=args.calibration
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    ident.fit["wall_s"] = round(time.perf_counter() - start, 3)
    corrected = _corrected_calibration(args, ident, system) if args.calibration_out else None
    write_parameters(ident, out)
    if corrected is not None:
        save_calibration(
            corrected, args.calibration_out, header=f"eddy-gym identify: {args.telemetry[0]}'s calibration, corrected"
        )
        print(f"wrote the corrected calibration {args.calibration_out}")
    for f in ident.fit.get("files", [ident.as_dict() | {"source": args.telemetry[0]}]):
        fit = f["fit"]
        print(f"{f['source']}: " + _values(f) + f" ({fit['latency_source']})")
        print(
            f"  {fit['estimator']}; calibration {_calibration(fit)}; {fit['windows']} windows of "
            f"{fit['window_s']:g} s, residual {fit['residual_rms_m'] * 1e3:.3f} mm RMS"
        )
    if "files" in ident.fit:
        print(f"pooled over {len(ident.fit['files'])} files: " + _values(ident.as_dict()))
    warning = undetermined_force_scale(ident.as_dict())
    if warning:
        print(warning)
    print(f"wrote {out}")
    return 0


def _corrected_calibration(args: argparse.Namespace, ident: Any, system: Any) -> Any:
    """The calibration corrected by the fitted calibration error and driver coupling (``--calibration-out``)."""
    from eddy_gym.identification.calibration_error import corrected_system

    fitted = (ident.fit.get("calibration_error") or {}).get("coefficients_in_prior_std")
    if fitted is None:
        raise CliError(
            f"--calibration-out: no calibration error was fitted ({_calibration(ident.fit)}); allowed with "
            "--calibration fit or dipoles on a trial whose reference moves"
        )
    return corrected_system(system, fitted, ident.fit["coupling"])


def undetermined_force_scale(d: dict) -> str | None:
    """A warning where the identification's JSON document ``d`` leaves the force scale open: not
    positive, or its std over a third of its value; else None."""
    s = d["force_scale"]
    if s["value"] > 0 and s["std"] <= s["value"] / 3.0:
        return None
    return (
        f"warning: this trial does not determine the force scale ({s['value']:.3g} +- {s['std']:.2g}); "
        "an identification trial does: --trajectory excite with --strategy min-power"
    )


def _values(d: dict) -> str:
    """One line of the five parameters of an identification's JSON document ``d``."""
    s, w, dr, lag, lat = (d[k] for k in ("force_scale", "weight_N", "drag_scale", "lag_s", "latency_s"))
    return (
        f"force scale {s['value']:.3f} +- {s['std']:.2g}, weight {w['value'] * 1e6:.2f} +- {w['std'] * 1e6:.2g} uN, "
        f"drag scale {dr['value']:.2f} +- {dr['std']:.2g}, lag {lag['value'] * 1e3:.1f} +- {lag['std'] * 1e3:.2g} ms, "
        f"latency {lat['value'] * 1e3:.1f} +- {lat['std'] * 1e3:.2g} ms"
    )


def _calibration(fit: dict) -> str:
    c = fit.get("calibration_error")
    if c is None:
        return "trusted"
    if "skipped" in c:
        return f"trusted ({c['skipped']})"
    prior = c.get("std_from_the_prior", {}).get("force_scale")
    of = "" if prior is None else f"; of the force scale's std, {prior:.2g} is what the calibration prior leaves open"
    return f"error fitted ({c['parameters']} parameters{of})"


def _identify_flags(p: argparse.ArgumentParser) -> None:
    from eddy_gym.identification import CALIBRATION_CHOICES, identify_file  # the simulation: not at startup

    p.add_argument(
        "telemetry",
        nargs="+",
        help="telemetry CSV (a rollout --log or a simulated trial's telemetry); several are fitted one by one "
        "and pooled (inverse-variance weighted)",
    )
    p.add_argument("--system", default="5coil", help="bundled name or mpem YAML path: the calibration the trial ran on")
    p.add_argument("--out", required=True, help="parameter file to write (JSON, SI units)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument(
        "--latency",
        default=default_of(identify_file, "latency"),
        choices=LATENCY_CHOICES,
        help="camera latency: from the latency_s column (column), from the data over 0-4 frames (fit), "
        "or the column when the log has one (auto)",
    )
    p.add_argument(
        "--calibration",
        default=default_of(identify_file, "calibration"),
        choices=CALIBRATION_CHOICES,
        help="fit a calibration error (each dipole's position, direction and strength, with a prior of "
        "1 mm, 1.5 deg, 4%%) beside the parameters (fit), or take the calibration as exact (trust)",
    )
    p.add_argument(
        "--calibration-out",
        default=None,
        help="also write the calibration corrected by the fitted error and coupling (mpem YAML), for "
        "eddy-gym evaluate --plant-calibration (one telemetry file)",
    )
    p.set_defaults(run=cmd_identify)


IDENTIFY = Command(
    "identify",
    "fit force scale, weight, drag, current lag and camera latency to trials' telemetry CSVs",
    _identify_flags,
)
