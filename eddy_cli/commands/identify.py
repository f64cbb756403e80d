"""``eddy-gym identify``: fit the plant parameters to one trial's telemetry (:mod:`eddy_gym.identification`).

Reads only what a rig records (the ``true_*`` columns of a simulated trial are ignored) and
writes ``{"force_scale", "weight_N", "drag_scale", "lag_s", "latency_s"}``, each
``{"value", "std"}`` in SI units, plus a ``fit`` record, atomically; ``--plant-file`` reads it.
A file the fit cannot use exits 2 with one line.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from eddy_cli.common import CliError, Command, default_of, load_system

__all__ = ["IDENTIFY", "cmd_identify", "LATENCY_CHOICES"]

LATENCY_CHOICES = ("auto", "column", "fit")


def cmd_identify(args: argparse.Namespace) -> int:
    """Fit the plant parameters to ``telemetry`` and write them to ``--out``."""
    from eddy_gym.identification import identify_file, write_parameters  # the simulation: not at startup

    out = Path(args.out)
    if out.is_dir():
        raise CliError(f"--out {str(out)!r} is a folder; allowed: a JSON file path")
    if out.exists() and not args.overwrite:
        raise CliError(f"--out {str(out)!r} exists: pass --overwrite to replace it")
    system = load_system(args.system)
    start = time.perf_counter()
    try:
        ident = identify_file(args.telemetry, system, latency=args.latency, system_name=args.system)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    ident.fit["wall_s"] = round(time.perf_counter() - start, 3)
    write_parameters(ident, out)
    f = ident.fit
    s, w, d, lag, lat = ident.force_scale, ident.weight_N, ident.drag_scale, ident.lag_s, ident.latency_s
    frames = f["latency_frames"]
    print(
        f"force scale {s.value:.3f} +- {s.std:.2g}, weight {w.value * 1e6:.2f} +- {w.std * 1e6:.2g} uN, "
        f"drag scale {d.value:.2f} +- {d.std:.2g}, lag {lag.value * 1e3:.1f} +- {lag.std * 1e3:.2g} ms, "
        f"latency {lat.value * 1e3:.1f} +- {lat.std * 1e3:.2g} ms ({frames} frame{'' if frames == 1 else 's'}, "
        f"{f['latency_source']})"
    )
    print(
        f"{f['estimator']}; {f['windows']} windows of {f['window_s']:g} s, residual {f['residual_rms_m'] * 1e3:.3f} mm "
        f"RMS; wrote {out}"
    )
    return 0


def _identify_flags(p: argparse.ArgumentParser) -> None:
    from eddy_gym.identification import identify_file  # the simulation: not at startup

    p.add_argument("telemetry", help="telemetry CSV (a rollout --log or a simulated trial's telemetry)")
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
    p.set_defaults(run=cmd_identify)


IDENTIFY = Command(
    "identify",
    "fit force scale, weight, drag, current lag and camera latency to one trial's telemetry CSV",
    _identify_flags,
)
