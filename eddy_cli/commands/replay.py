"""``eddy-gym replay``: a rig run's recorded frames through the localizer, the observer and a policy, offline.

``eddy-gym replay run-detections.csv [--policy P]`` reads the detection log and the rollout log
beside it (``run.csv``; ``--log`` to name another), takes the system, trajectory, cameras, policy
and fix settings from the run's sidecar (``run.json``) unless given, and prints what the replay
measured and commanded against the run. ``--out replay.csv`` writes every update (SI units). Exit 0,
or 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from eddy_cli.commands.hardware import TRAJECTORY_CHOICES, add_fix_check_flags, import_bridge
from eddy_cli.common import (
    OBSERVER_CHOICES,
    POLICY_NAMES,
    STRATEGY_CHOICES,
    TUNING_CHOICES,
    CliError,
    Command,
    compile_notice,
    load_system,
)
from eddy_cli.evaluation_run import PolicyChoice
from eddy_gym.policy import EnvSpec
from eddy_gym.sensing.cameras import load_cameras
from eddy_gym.tasks.trajectories import make_trajectory

__all__ = ["REPLAY", "cmd_replay"]


def _sidecar_of(log: Path) -> dict[str, Any]:
    try:
        doc = json.loads(log.with_suffix(".json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay ``detections`` with ``--policy`` and print the comparison with the run."""
    from eddy_cli.policies import resolve_policy
    from hardware_bridge.replay import replay, telemetry_path_of, write_replay
    from hardware_bridge.runner import RigSystem, RolloutConfig

    detections = Path(args.detections)
    if not detections.is_file():
        raise CliError(f"detection log {str(detections)!r} does not exist")
    try:
        log = Path(args.log) if args.log else telemetry_path_of(detections)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    sidecar = _sidecar_of(log)
    run_config: dict[str, Any] = sidecar["config"] if isinstance(sidecar.get("config"), dict) else {}
    system_name = args.system or sidecar.get("system") or "5coil"
    trajectory_name = args.trajectory or sidecar.get("trajectory") or "cube"
    policy_name = args.policy or sidecar.get("policy") or "pid-sqp"
    own = sidecar if policy_name == sidecar.get("policy") else {}  # the run's pid-sqp options, for its own policy only
    strategy = args.strategy or own.get("strategy") or PolicyChoice.strategy
    observer = args.observer or own.get("observer") or PolicyChoice.observer
    tuning = args.tuning or own.get("tuning") or PolicyChoice.tuning
    if trajectory_name not in TRAJECTORY_CHOICES:
        raise CliError(f"trajectory {trajectory_name!r} (from the run's sidecar); allowed: {list(TRAJECTORY_CHOICES)}")
    system = load_system(system_name)
    if system.workspace is None:
        raise CliError(f"system {system.name!r} has no workspace")
    try:
        cameras = load_cameras(args.cameras) if args.cameras else _sidecar_cameras(sidecar, log)
        config = RolloutConfig(
            control_hz=float(run_config.get("control_hz", RolloutConfig.control_hz)),
            sync_window=args.sync_window or float(run_config.get("sync_window", RolloutConfig.sync_window)),
            prediction_gate=args.prediction_gate
            or float(run_config.get("prediction_gate", RolloutConfig.prediction_gate)),
        )
    except (ValueError, TypeError) as exc:
        raise CliError(str(exc)) from None
    compile_notice()
    rig = RigSystem.of(system)
    spec = EnvSpec.from_parts(system.name, rig.layout, config.control_hz)
    trajectory = make_trajectory(trajectory_name, system.workspace)
    try:
        policy = resolve_policy(policy_name, system, strategy, trajectory_name, observer, tuning=tuning)
        result = replay(detections, cameras, policy, spec, rig, trajectory, telemetry=log, config=config)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    print(f"replay of {log.name} with {policy_name} ({system.name}, {trajectory_name}): {result.summary()}")
    if args.out:
        out = write_replay(result, args.out, system.n_coils)
        print(f"wrote {out} ({len(result.rows)} updates)")
    return 0


def _sidecar_cameras(sidecar: dict[str, Any], log: Path) -> list[Any]:
    """The run's cameras as its sidecar recorded them (projection, size, distortion)."""
    from eddy_gym.sensing.cameras import PinholeCamera

    cams = sidecar.get("cameras")
    if not isinstance(cams, list) or not cams or not all(isinstance(c, dict) and "width" in c for c in cams):
        raise ValueError(
            f"the run's sidecar {str(log.with_suffix('.json'))!r} holds no cameras with their size: pass --cameras"
        )
    return [
        PinholeCamera(str(c["name"]), c["projection"], int(c["width"]), int(c["height"]), str(c.get("source", "")),
                      tuple(c.get("distortion") or ()))
        for c in cams
    ]  # fmt: skip


def _replay_flags(p: argparse.ArgumentParser) -> None:
    import_bridge(p)
    p.add_argument("detections", help="the run's detection log (<log>-detections.csv)")
    p.add_argument("--cameras", help="camera file (YAML) to try (default: the run's cameras, from its sidecar)")
    p.add_argument("--log", help="the run's telemetry CSV (default: beside the detection log)")
    p.add_argument("--policy", help=f"{', '.join(POLICY_NAMES)}, or a trained model path (default: the run's)")
    p.add_argument("--strategy", choices=STRATEGY_CHOICES, help="pid-sqp's current reference (default: the run's)")
    p.add_argument("--observer", choices=OBSERVER_CHOICES, help="pid-sqp's observer (default: the run's)")
    p.add_argument("--tuning", choices=TUNING_CHOICES, help="pid-sqp's loop tuning (default: the run's)")
    p.add_argument("--system", help="bundled name or mpem YAML path (default: the run's, from its sidecar)")
    p.add_argument("--trajectory", choices=TRAJECTORY_CHOICES, help="reference (default: the run's)")
    add_fix_check_flags(p, default_none=True)
    p.add_argument("--out", help="write every replayed update to this CSV")
    p.set_defaults(run=cmd_replay)


REPLAY = Command(
    "replay",
    "re-run a rig run's recorded frames through the localizer, the observer and a policy, offline",
    _replay_flags,
)
