"""``eddy-gym rollout``, ``eddy-gym emulate`` and ``eddy-gym calibrate-camera``: the hardware bridge's commands.

Millimetres at this edge only for calibration points; everything else is SI (s, A, A/s).
A rollout that stops on a fault exits 1 with one line saying why; a signal exits 128 + its
number; bad arguments exit 2. The flags' defaults are the bridge's own (:mod:`hardware_bridge`),
read when the command's parser is built: the bridge imports OpenCV and the simulation, never at startup.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from eddy_cli.common import (
    OBSERVER_CHOICES,
    POLICY_NAMES,
    RANDOMIZE_CHOICES,
    STRATEGY_CHOICES,
    TUNING_CHOICES,
    CliError,
    Command,
    compile_notice,
    default_of,
    describe_os_error,
    exit_missing_extra,
    load_system,
    nonneg_float,
    parse_vector,
    port_type,
    positive_float,
    seed_type,
    starts_type,
    stop_on_signals,
    terminal_safe,
)
from eddy_cli.evaluation_run import PolicyChoice
from eddy_cli.plant_options import add_plant_arguments, plant_kwargs
from eddy_gym.policy import EnvSpec, check_spec
from eddy_gym.sensing.cameras import PinholeCamera, load_cameras, save_cameras
from eddy_gym.tasks.trajectories import make_trajectory

__all__ = [
    "ROLLOUT",
    "EMULATE",
    "CALIBRATE_CAMERA",
    "EXIT_FAULT",
    "TRAJECTORY_CHOICES",
    "add_fix_check_flags",
    "import_bridge",
]

EXIT_FAULT = 1
"""A rollout stopped by a fault (the runner's ``EXIT_FAULT``; tested equal)."""
TRAJECTORY_CHOICES = ("cube", "hold", "excite")
"""The trajectories a rig runs (``random`` draws a path per trial: a simulation's)."""


def import_bridge(p: argparse.ArgumentParser) -> None:
    """Import the bridge (its OpenCV settings precede the first ``cv2`` import); exit 2 with one line without it."""
    try:
        importlib.import_module("hardware_bridge")
        importlib.import_module("cv2")
    except ImportError as exc:
        exit_missing_extra(p, "the hardware bridge needs the 'hardware' extra", "hardware", exc)


def _coefficients(text: str) -> tuple[float, ...]:
    """Comma-separated lens coefficients (OpenCV's k1, k2, p1, p2[, k3, ...])."""
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated numbers, e.g. -0.25,0.08,0,0,0") from None
    if len(values) not in (4, 5, 8, 12, 14) or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: expected 4, 5, 8, 12 or 14 finite coefficients")
    return values


def _trajectory(system: Any, name: str) -> Any:
    return make_trajectory(name, system.workspace)


def _sidecar(args: argparse.Namespace, address: Any, cameras: list[PinholeCamera], config: Any) -> dict[str, Any]:
    """The rollout's JSON sidecar as it starts: the command, the policy, the driver, the cameras and the settings."""
    safety = config.safety
    return {
        "kind": "eddy-gym rollout",
        "command": ["eddy-gym", *getattr(args, "argv", [])],
        "system": args.system,
        "policy": args.policy,
        "strategy": args.strategy if args.policy == "pid-sqp" else None,
        "observer": args.observer if args.policy == "pid-sqp" else None,
        "tuning": args.tuning if args.policy == "pid-sqp" else None,
        "trajectory": args.trajectory,
        "driver": str(address),
        "cameras": [
            {
                "name": c.name,
                "source": c.source,
                "projection": c.projection.tolist(),
                "distortion": list(c.distortion),
                "width": c.width,
                "height": c.height,
            }
            for c in cameras
        ],
        "config": {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items() if k != "safety"
        },
        "safety": {
            "current_limit": safety.current_limit,
            "slew_rate": safety.slew,  # the file's key since its first version
            "continuous": safety.i_cont,
            "thermal_budget": safety.budget,
        },
        "units": "SI (m, s, A); t counts from the start of the loop (after arming), policy_t from the hand-over",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def cmd_rollout(args: argparse.Namespace) -> int:
    """Run ``--policy`` on the rig (or the emulator) behind ``--driver`` and ``--cameras``, logging to ``--log``."""
    from eddy_cli.policies import resolve_policy, start_currents  # the controllers' kernels: not at startup
    from hardware_bridge.runner import RigSystem, RolloutConfig
    from hardware_bridge.safety import SafetyLimits
    from hardware_bridge.session import StartError, run_rollout
    from hardware_bridge.status_line import StatusLine, format_rollout_status
    from hardware_bridge.transport import parse_driver_url

    system = load_system(args.system)
    if system.workspace is None:
        raise CliError(f"system {system.name!r} has no workspace")
    try:
        address = parse_driver_url(args.driver)
        cameras = load_cameras(args.cameras)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not address.is_loopback and not args.confirm_hardware and not args.dry_run:
        raise CliError(
            f"--driver {address} is not on this machine: real coils will be energised; "
            "pass --confirm-hardware to arm it (or --dry-run to check the setup without current)"
        )
    log = Path(args.log)
    if log.exists() and not args.overwrite:
        raise CliError(f"--log {str(log)!r} exists: pass --overwrite to replace it")
    try:
        safety = SafetyLimits(system.current_limit, args.slew_limit, args.thermal_continuous, args.thermal_budget)
        traj = _trajectory(system, args.trajectory)
        config = RolloutConfig(
            control_hz=args.control_hz,
            duration=args.duration,
            hold_currents=None,
            hold_timeout=args.hold_timeout,
            lost_timeout=args.lost_timeout,
            dry_run=args.dry_run,
            safety=safety,
            frame_lock=not args.no_frame_lock,
            sync_window=args.sync_window,
            prediction_gate=args.prediction_gate,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    compile_notice()
    t_start = time.perf_counter()
    rig = RigSystem.of(system)
    spec = EnvSpec.from_parts(system.name, rig.layout, args.control_hz)
    try:
        policy = resolve_policy(args.policy, system, args.strategy, args.trajectory, args.observer, tuning=args.tuning)
        check_spec(policy, spec, f"--policy {args.policy}")
        hold = start_currents(system, traj.start)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    config = dataclasses.replace(config, hold_currents=tuple(float(c) for c in hold))
    sidecar = _sidecar(args, address, cameras, config)

    def before_run(rollout: Any) -> None:
        sidecar["startup_s"] = time.perf_counter() - t_start
        rollout.telemetry.write_sidecar(sidecar)

    status = StatusLine(sys.stderr, enabled=not args.no_progress)
    with stop_on_signals() as stop:
        try:
            result, rollout = run_rollout(
                policy, spec, rig, traj, address, cameras, log, config, lambda: stop.signum,
                reply_timeout=args.reply_timeout, camera_timeout=args.camera_timeout, before_run=before_run,
                on_update=(lambda st: status.show(format_rollout_status(st))) if status.active else None,
            )  # fmt: skip
        except StartError as exc:
            status.close()
            print(f"eddy-gym rollout: {terminal_safe(exc)}", file=sys.stderr)
            return EXIT_FAULT
        except ValueError as exc:  # the configuration does not fit the system; nothing was armed
            status.close()
            raise CliError(str(exc)) from None
        status.close()
    sidecar.update(
        device=rollout.device, reason=result.reason, exit_code=result.exit_code, rows=result.rows, stats=result.stats
    )
    rollout.telemetry.write_sidecar(sidecar)
    rmse = result.stats.get("rmse_measured_mm")
    lat = result.stats.get("frame_to_command_s", {})
    summary = (
        f"{result.rows} rows in {log}"
        + (f"; RMSE of the measured position {rmse:.3f} mm" if rmse is not None else "")
        + (
            f"; frame to command median {lat['median'] * 1e3:.1f} ms, p99 {lat['p99'] * 1e3:.1f} ms"
            if lat.get("median")
            else ""
        )
    )
    if result.completed:
        print(f"{result.reason}: {summary}")
        return 0
    print(
        f"eddy-gym rollout: {terminal_safe(result.reason)} ({summary}; {result.stats.get('safe_state', '')})",
        file=sys.stderr,
    )
    return result.exit_code


def cmd_emulate(args: argparse.Namespace) -> int:
    """Serve an emulated coil driver and cameras on 127.0.0.1 until SIGINT/SIGTERM or ``--duration``."""
    from hardware_bridge.emulator import Emulator
    from hardware_bridge.image_effects import ImageEffects
    from hardware_bridge.status_line import STATUS_INTERVAL_S, StatusLine, format_emulator_status

    out = Path(args.cameras_out)
    if out.exists():
        out.unlink()  # its appearance is the readiness signal: never leave a stale one
    system = load_system(args.system)
    compile_notice()
    try:
        plant = plant_kwargs(args)
        traj = _trajectory(system, args.trajectory)
        emu = Emulator(
            system,
            args.port,
            traj,
            args.seed,
            plant.get("randomize", False),
            args.watchdog,
            fps=args.fps,
            camera_port=args.camera_port,
            plant=plant.get("plant", "nominal"),
            plant_set=plant.get("plant_set"),
            effects=ImageEffects(args.lens_distortion, args.exposure, args.bubbles),
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot serve on 127.0.0.1 port {args.port}: {describe_os_error(exc)}") from None
    with stop_on_signals() as stop:
        try:
            emu.start()
            emu.write_camera_file(out)
            print(
                f"emulating {system.name}: driver {emu.driver_url}, cameras "
                f"{[c.source for c in emu.served_cameras()]}; camera file {out}",
                flush=True,
            )
            status = StatusLine(sys.stderr, enabled=not args.no_progress)
            t0 = time.monotonic()
            end = t0 + args.duration if args.duration else math.inf
            while not stop.wait(min(STATUS_INTERVAL_S, max(end - time.monotonic(), 0.0))):
                if time.monotonic() >= end:
                    break
                status.show(format_emulator_status(emu.device.truth(), emu.device.counters, time.monotonic() - t0))
            status.close()
        finally:
            emu.stop()
            if out.exists():
                out.unlink()
    c = emu.device.counters
    print(f"emulator stopped: {c.connections} connections, {c.sets} sets, {c.trips} trips, {c.errors} bad requests")
    return 0


def _read_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The points (m) and their pixels of a calibration CSV."""
    need = ["x_mm", "y_mm", "z_mm", "u_px", "v_px"]
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise CliError(describe_os_error(exc)) from None
    if not rows or any(k not in rows[0] for k in need):
        raise CliError(f"{path}: expected a CSV with columns {need}")
    try:
        table = np.array([[float(r[k]) for k in need] for r in rows])
    except (TypeError, ValueError):
        raise CliError(f"{path}: every {need} entry must be a number") from None
    return table[:, :3] * 1e-3, table[:, 3:]


def cmd_calibrate_camera(args: argparse.Namespace) -> int:
    """Fit a camera's projection to known points and write (or add it to) the camera file."""
    from hardware_bridge.camera_calibration import fit_projection

    points, pixels = _read_points(Path(args.points))
    try:
        fit = fit_projection(points, pixels)
        dist = tuple(parse_vector(args.distortion, None, "--distortion")) if args.distortion else ()
        source: str | int = int(args.source) if args.source.isdigit() else args.source
        cam = PinholeCamera(args.name, fit.projection, args.width, args.height, source, dist)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    out = Path(args.out)
    cams = []
    if out.exists():
        try:
            cams = [c for c in load_cameras(out) if c.name != args.name]
        except ValueError as exc:
            raise CliError(f"cannot add to {out}: {exc}") from None
    save_cameras([*cams, cam], out)
    print(
        f"{args.name}: {len(points)} points, reprojection RMS {fit.rms_px:.3f} px (max {fit.max_px:.3f} px); "
        f"wrote {out} ({len(cams) + 1} cameras)"
    )
    return 0


def add_fix_check_flags(p: argparse.ArgumentParser, default_none: bool = False) -> None:
    """``--sync-window`` and ``--prediction-gate``: how fixes are grouped and checked (rollout, replay;
    ``default_none``: no default, the caller takes the run's)."""
    from hardware_bridge.runner import RolloutConfig

    for flag, default, what in (
        ("--sync-window", RolloutConfig.sync_window, "the frames of one fix arrived within this of each other (s)"),
        ("--prediction-gate", RolloutConfig.prediction_gate, "reject a fix farther than this from the prediction (m)"),
    ):
        if default_none:
            p.add_argument(flag, type=positive_float, default=None, help=f"{what}; default: the run's ({default:g})")
        else:
            p.add_argument(flag, type=positive_float, default=default, help=what)


def _rollout_flags(p: argparse.ArgumentParser) -> None:
    import_bridge(p)
    from hardware_bridge.runner import RolloutConfig
    from hardware_bridge.safety import SafetyLimits
    from hardware_bridge.session import run_rollout

    pos = positive_float
    p.add_argument("--system", default="5coil", help="bundled name or mpem YAML path (the rig's calibration)")
    p.add_argument(
        "--policy",
        default="pid-sqp",
        help=f"{', '.join(POLICY_NAMES)}, or a trained model path (.zip, .onnx)",
    )
    p.add_argument(
        "--strategy", default=PolicyChoice.strategy, choices=STRATEGY_CHOICES, help="current reference (pid-sqp)"
    )
    p.add_argument(
        "--observer", default=PolicyChoice.observer, choices=OBSERVER_CHOICES,
        help="pid-sqp's observer (paper, force-scale)",
    )  # fmt: skip
    p.add_argument(
        "--tuning", default=PolicyChoice.tuning, choices=TUNING_CHOICES,
        help="pid-sqp's filter noise model and PID bandwidth (paper, tuned)",
    )  # fmt: skip
    p.add_argument("--trajectory", default="cube", choices=TRAJECTORY_CHOICES, help="reference trajectory")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no live status line (time, phase, RMSE so far, late/missed updates, fix rate; only on a terminal)",
    )
    p.add_argument(
        "--duration", type=pos, default=RolloutConfig.duration, help="policy run time (s; default: the trajectory's)"
    )
    p.add_argument("--driver", required=True, help="tcp://host:port or serial:///dev/ttyUSB0?baud=115200")
    p.add_argument("--cameras", required=True, help="camera file (YAML)")
    p.add_argument("--log", required=True, help="telemetry CSV (a JSON sidecar is written beside it)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --log")
    p.add_argument("--dry-run", action="store_true", help="never arm: cameras, detection and the policy only")
    p.add_argument("--confirm-hardware", action="store_true", help="allow arming a driver that is not on loopback")
    p.add_argument(
        "--control-hz", type=pos, default=RolloutConfig.control_hz, help="update rate (Hz); must match the policy's"
    )
    p.add_argument(
        "--hold-timeout", type=pos, default=RolloutConfig.hold_timeout, help="longest wait for a steady detection (s)"
    )
    p.add_argument(
        "--lost-timeout", type=pos, default=RolloutConfig.lost_timeout,
        help="stop after this long without a position (s)",
    )  # fmt: skip
    p.add_argument(
        "--camera-timeout", type=pos, default=default_of(run_rollout, "camera_timeout"),
        help="a camera silent this long is lost (s)",
    )  # fmt: skip
    p.add_argument(
        "--reply-timeout", type=pos, default=default_of(run_rollout, "reply_timeout"),
        help="longest wait for a driver reply (s)",
    )  # fmt: skip
    p.add_argument(
        "--no-frame-lock", action="store_true",
        help="keep the loop's phase fixed instead of running each update just after the newest frame",
    )  # fmt: skip
    add_fix_check_flags(p)
    p.add_argument("--slew-limit", type=pos, default=SafetyLimits.slew, help="largest commanded |dI/dt| (A/s)")
    p.add_argument(
        "--thermal-continuous",
        type=pos,
        default=SafetyLimits.continuous,
        help="I^2 t: current a coil may hold indefinitely (A; default the limit: no derating)",
    )
    p.add_argument(
        "--thermal-budget",
        type=nonneg_float,
        default=SafetyLimits.thermal_budget,
        help="I^2 t budget above it (A^2 s; default 108,000 for a 100 A limit)",
    )
    p.set_defaults(run=cmd_rollout)


def _emulate_flags(p: argparse.ArgumentParser) -> None:
    import_bridge(p)
    from hardware_bridge.emulator import Emulator

    p.add_argument("--system", default=default_of(Emulator, "system"))
    p.add_argument(
        "--port", type=port_type, default=default_of(Emulator, "port"),
        help="driver TCP port (0: any free one; see the camera file's driver key)",
    )  # fmt: skip
    p.add_argument(
        "--camera-port", type=port_type, default=default_of(Emulator, "camera_port"),
        help="HTTP port of the camera streams (0: any)",
    )  # fmt: skip
    p.add_argument("--cameras-out", required=True, help="camera file to write once everything serves")
    p.add_argument(
        "--no-progress", action="store_true", help="no live status line (there is none unless stderr is a terminal)"
    )
    p.add_argument(
        "--trajectory", default=default_of(Emulator, "trajectory"), choices=TRAJECTORY_CHOICES,
        help="the sample starts at its start point",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=seed_type, default=default_of(Emulator, "seed"),
        help="seeds the plant's trial variation and the images",
    )  # fmt: skip
    add_plant_arguments(p, RANDOMIZE_CHOICES)
    p.add_argument(
        "--watchdog", type=positive_float, default=default_of(Emulator, "watchdog_s"), help="watchdog period (s)"
    )
    p.add_argument("--fps", type=positive_float, default=default_of(Emulator, "fps"), help="camera frame rate (Hz)")
    p.add_argument(
        "--lens-distortion", type=_coefficients, default=(),
        help="render through a lens with these OpenCV coefficients, e.g. --lens-distortion=-0.25,0.08,0,0,0 (the camera file carries them)",
    )  # fmt: skip
    p.add_argument(
        "--exposure", type=nonneg_float, default=0.0, help="exposure time (s): a moving sphere blurs (0: sharp)"
    )
    p.add_argument(
        "--bubbles", type=nonneg_float, default=0.0,
        help="probability per camera and frame of a bubble on the sphere, an outlier (0-1)",
    )  # fmt: skip
    p.add_argument(
        "--duration", type=positive_float, default=None, help="stop after this long (s; default: until SIGINT/SIGTERM)"
    )
    p.set_defaults(run=cmd_emulate)


def _calibrate_camera_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--points", required=True, help="CSV with columns x_mm, y_mm, z_mm, u_px, v_px (undistorted pixels)")
    p.add_argument("--name", required=True, help="camera name (replaces an entry of that name in --out)")
    p.add_argument("--source", default="0", help="OpenCV index, file or URL")
    p.add_argument("--width", type=starts_type, default=640, help="image width (px)")
    p.add_argument("--height", type=starts_type, default=480, help="image height (px)")
    p.add_argument("--distortion", default=None, help="OpenCV lens coefficients k1,k2,p1,p2[,k3]")
    p.add_argument("--out", required=True, help="camera file to write or add to")
    p.set_defaults(run=cmd_calibrate_camera)


ROLLOUT = Command("rollout", "run a policy on the coil array and cameras (or the emulator)", _rollout_flags)
EMULATE = Command("emulate", "emulate the coil driver and cameras on 127.0.0.1 (for rollout)", _emulate_flags)
CALIBRATE_CAMERA = Command(
    "calibrate-camera",
    "fit a camera's projection (DLT) from known points and write the camera file",
    _calibrate_camera_flags,
)
