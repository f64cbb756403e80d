"""Replay a rig run offline: the recorded frames' fixes through the observer and a policy, no rig.

A rollout logs every camera frame's detection (``<log>-detections.csv``) and every control update
(``<log>.csv``).  :func:`replay` feeds the frames to a :class:`~hardware_bridge.localization.Localizer`
at the recorded update times (each update sees the frames detected by then: arrival plus detection
time), hands over at
the recorded hand-over, and runs the observation and ``policy`` on every update after it, with the
rollout's own checks (the two-view rule, the prediction gate) and its safety layer.  The sample does
not respond to the replayed currents: the replay answers "what would this policy (or these camera
settings, or this calibration) have measured and commanded on these frames", which is how a rig
run is debugged without the rig.  The replayed policy sees its own commands as the last commanded
currents; with the run's own policy and settings the replay reproduces the run's fixes and commands.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eddy_gym.observation import Observer
from eddy_gym.policy import EnvSpec, check_spec
from eddy_gym.sensing.cameras import PinholeCamera
from eddy_gym.tasks.trajectories import Trajectory
from hardware_bridge.cameras import FrameResult
from hardware_bridge.detection import Detection, intrinsics_of, undistort_detection
from hardware_bridge.localization import Fix, Localizer
from hardware_bridge.runner import RigSystem, RolloutConfig, gate_fix, policy_update
from hardware_bridge.safety import CurrentLimiter, SafetyLimits
from hardware_bridge.telemetry_log import DETECTION_COLUMNS

__all__ = ["ReplayResult", "replay", "read_detections", "telemetry_path_of", "replay_columns", "write_replay"]


def telemetry_path_of(detections: str | Path) -> Path:
    """The rollout log beside a detection log: ``run-detections.csv`` -> ``run.csv``."""
    p = Path(detections)
    if not p.stem.endswith("-detections"):
        raise ValueError(f"{p}: a detection log is named <log>-detections.csv; pass the run's log explicitly")
    return p.with_name(p.stem[: -len("-detections")] + p.suffix)


def _read_csv(path: Path, needed: Sequence[str], what: str) -> dict[str, NDArray[np.float64]]:
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ValueError(f"{what} {str(path)!r}: {exc.strerror or exc}") from None
    if not rows:
        raise ValueError(f"{what} {str(path)!r} is empty; allowed: a CSV with a header row")
    header = rows[0]
    missing = [c for c in needed if c not in header]
    if missing:
        raise ValueError(
            f"{what} {str(path)!r} lacks the columns {missing}; allowed: the bridge's log ({list(needed)})"
        )
    body = [r for r in rows[1:] if r]
    out: dict[str, NDArray[np.float64]] = {}
    for k, name in enumerate(header):
        try:
            out[name] = np.array([float(r[k]) if k < len(r) and r[k] != "" else np.nan for r in body])
        except ValueError:
            bad = next(r for r in body if k < len(r) and not _is_float(r[k]))
            raise ValueError(f"{what} {str(path)!r}: column {name!r} holds {bad[k][:20]!r}, not a number") from None
    return out


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_detections(path: str | Path, n_cameras: int) -> list[list[FrameResult]]:
    """Each camera's frames from a detection log, oldest first (times on the run's clock, s)."""
    cols = _read_csv(Path(path), DETECTION_COLUMNS, "detection log")
    cams = cols["camera"]
    if cams.size and (np.any(~np.isfinite(cams)) or cams.min() < 0 or cams.max() >= n_cameras):
        raise ValueError(
            f"detection log {str(path)!r}: camera indices {sorted(set(cams.tolist()))} do not fit the "
            f"{n_cameras} cameras of the camera file"
        )
    frames: list[list[FrameResult]] = [[] for _ in range(n_cameras)]
    for j in np.argsort(cols["t"], kind="stable"):
        found = bool(cols["found"][j])
        det = Detection(float(cols["u"][j]), float(cols["v"][j]), float(cols["area_px"][j]), found)
        frames[int(cams[j])].append(
            FrameResult(int(cols["frame"][j]), float(cols["t"][j]), det, float(cols["u_raw"][j]),
                        float(cols["v_raw"][j]), float(cols["process_s"][j]))
        )  # fmt: skip
    return frames


def _undistorted(frames: list[FrameResult], camera: PinholeCamera) -> list[FrameResult]:
    """The frames' detections as ``camera`` sees them: the raw pixels undistorted with its lens
    coefficients (the log's own undistorted pixels are the run's camera file's, not ``camera``'s)."""
    k = intrinsics_of(camera.projection) if camera.distortion else None
    raw = (Detection(f.raw_u, f.raw_v, f.detection.area, f.detection.found) for f in frames)
    return [replace(f, detection=undistort_detection(d, k, camera.distortion)) for f, d in zip(frames, raw)]


REPLAY_COLUMNS_BASE = ["t", "policy_t", "meas_x", "meas_y", "meas_z", "meas_t", "fix_views", "fix_rejected"]


def replay_columns(n_coils: int) -> list[str]:
    """The replay CSV's header: the update, the replayed fix, the replayed and the recorded commands (A)."""
    return (
        REPLAY_COLUMNS_BASE
        + ["est_x", "est_y", "est_z"]
        + [f"i_cmd_{k}" for k in range(n_coils)]
        + [f"i_cmd_recorded_{k}" for k in range(n_coils)]
    )


@dataclass
class ReplayResult:
    """What the replay found (SI units; ``*_mm`` in mm)."""

    updates: int = 0
    policy_updates: int = 0
    fixes: int = 0
    fixes_matching_the_run: int = 0
    """Replayed fixes equal (within 1 um) to the run's ``meas_*`` at the same update."""
    recorded_fixes: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    rmse_measured_mm: float | None = None
    command_difference_A: dict[str, float] = field(default_factory=dict)
    """Median and largest |replayed - recorded| command over the policy's updates (A)."""
    rows: list[list[float]] = field(default_factory=list)

    def summary(self) -> str:
        parts = [
            f"{self.updates} updates ({self.policy_updates} with the policy)",
            f"{self.fixes} fixes ({self.fixes_matching_the_run} equal to the run's, which had {self.recorded_fixes})",
            "rejected " + ", ".join(f"{v} {k}" for k, v in self.rejected.items()),
        ]
        if self.rmse_measured_mm is not None:
            parts.append(f"RMSE of the measured position {self.rmse_measured_mm:.3f} mm")
        if self.command_difference_A:
            d = self.command_difference_A
            parts.append(f"commands vs the run's: median {d['median']:.3g} A, largest {d['max']:.3g} A")
        return "; ".join(parts)


def replay(
    detections: str | Path,
    cameras: Sequence[PinholeCamera],
    policy: Any,
    spec: EnvSpec,
    system: RigSystem,
    trajectory: Trajectory,
    telemetry: str | Path | None = None,
    config: RolloutConfig | None = None,
) -> ReplayResult:
    """Replay the run of ``detections`` (and its log ``telemetry``, by default beside it) with ``policy``.

    :param cameras: the camera file's cameras (the run's, or another calibration to try: its lens
        coefficients undistort the log's raw pixels)
    :param config: the rollout settings to replay with (sync window, prediction gate, safety; default the defaults)
    :raises ValueError: a log that is not the bridge's, or a policy that does not fit ``spec``
    """
    config = config or RolloutConfig(control_hz=spec.control_hz)
    check_spec(policy, spec, "the policy")
    frames = [
        _undistorted(cam_frames, cam) for cam_frames, cam in zip(read_detections(detections, len(cameras)), cameras)
    ]
    tel_path = Path(telemetry) if telemetry is not None else telemetry_path_of(detections)
    n = system.n_coils
    i_cmd = [f"i_cmd_{k}" for k in range(n)]
    tel = _read_csv(tel_path, ["t", "phase", "policy_t", "meas_x", "meas_y", "meas_z", *i_cmd], "rollout log")
    times, phase = tel["t"], tel["phase"]
    recorded_meas = np.stack([tel["meas_x"], tel["meas_y"], tel["meas_z"]], axis=1)
    recorded_cmd = np.stack([tel[c] for c in i_cmd], axis=1)
    handover_rows = np.nonzero(phase == 1)[0]
    handover = float(times[handover_rows[0]] - tel["policy_t"][handover_rows[0]]) if handover_rows.size else math.inf
    span = float(np.nanmax(tel["policy_t"])) if handover_rows.size else 0.0
    settle = trajectory.settle if span > trajectory.settle else 0.0  # as the run scored its RMSE

    localizer = Localizer(cameras, system.workspace, sync_window=config.sync_window)
    observer = Observer(system.layout)
    limiter = CurrentLimiter(config.safety or SafetyLimits(system.current_limit), n)
    sent = recorded_cmd[0].copy() if np.all(np.isfinite(recorded_cmd[0])) else np.zeros(n)
    limiter.reset(sent)
    result = ReplayResult(recorded_fixes=0)
    cursor = [0] * len(frames)
    gated = 0
    last_policy_t: float | None = None
    last_t = times[0] - 1.0 / config.control_hz if times.size else 0.0
    errors: list[float] = []
    diffs: list[float] = []
    started = False
    for i, now in enumerate(times):
        batch: list[list[FrameResult]] = []
        for k, cam in enumerate(frames):
            j = cursor[k]
            # a frame is stamped as it arrives and ready once detected: the run drained it if ready by then
            while cursor[k] < len(cam) and cam[cursor[k]].t + max(cam[cursor[k]].process_s, 0.0) <= now + 1e-9:
                cursor[k] += 1
            batch.append(cam[j : cursor[k]])
        fix: Fix = localizer.update(batch, float(now))
        in_policy = now >= handover - 1e-9
        if in_policy and started:
            kept, rejected_here = gate_fix(fix, policy, observer, config.prediction_gate, handover, last_policy_t)
            if rejected_here > 0:
                localizer.revoke(fix)
                gated += 1
            fix = kept
        policy_t = math.nan
        est = np.full(3, np.nan)
        if in_policy:
            if not started:
                start = fix.position if fix.ok else recorded_meas[i]
                if not np.all(np.isfinite(start)):
                    raise ValueError(f"rollout log {str(tel_path)!r}: no position at the hand-over (row {i})")
                observer.reset(0.0, start)
                policy.reset()
                started = True
            policy_t = float(now - handover)
            ref, requested, est = policy_update(
                policy, observer, trajectory, system, policy_t, fix, handover, sent, result.policy_updates == 0
            )
            last_policy_t = policy_t
            result.policy_updates += 1
            if np.all(np.isfinite(observer.measured_position)) and policy_t >= settle:
                errors.append(float(np.linalg.norm(observer.measured_position - ref)))
        else:
            requested = recorded_cmd[i] if np.all(np.isfinite(recorded_cmd[i])) else sent
        sent = limiter.apply(requested, float(now - last_t))
        last_t = float(now)
        if in_policy and np.all(np.isfinite(recorded_cmd[i])):
            diffs.append(float(np.max(np.abs(sent - recorded_cmd[i]))))
        result.updates += 1
        result.fixes += int(fix.ok)
        recorded_new = i == 0 or not np.array_equal(recorded_meas[i], recorded_meas[i - 1], equal_nan=True)
        result.recorded_fixes += int(recorded_new and np.all(np.isfinite(recorded_meas[i])))
        if fix.ok and np.all(np.isfinite(recorded_meas[i])) and np.linalg.norm(fix.position - recorded_meas[i]) < 1e-6:
            result.fixes_matching_the_run += 1
        result.rows.append(
            [float(now), policy_t, *(fix.position if fix.ok else [math.nan] * 3), fix.t if fix.ok else math.nan,
             fix.views, fix.rejected, *est, *sent, *recorded_cmd[i]]
        )  # fmt: skip
    result.rejected = {
        "inconsistent": localizer.rejected,
        "two-view": localizer.rejected_two_view,
        "by prediction": gated,
        "stale (older than the last fix)": localizer.stale,
    }
    if errors:
        result.rmse_measured_mm = float(np.sqrt(np.mean(np.square(errors))) * 1e3)
    if diffs:
        result.command_difference_A = {"median": float(np.median(diffs)), "max": float(np.max(diffs))}
    return result


def write_replay(result: ReplayResult, path: str | Path, n_coils: int) -> Path:
    """The replay's rows as CSV (SI units; empty cells where there is no value)."""
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(replay_columns(n_coils))
        for row in result.rows:
            w.writerow(["" if isinstance(v, float) and math.isnan(v) else repr(round(float(v), 9)) for v in row])
    return p
