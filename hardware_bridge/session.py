"""One call that wires a rollout together: connect the driver, start the cameras, run, close.

:func:`run_rollout` is what ``eddy-gym rollout`` (and the benchmarks) call: it opens the
driver's transport, starts one :class:`~hardware_bridge.cameras.CameraStream` per camera,
runs a :class:`~hardware_bridge.runner.Rollout` and always stops the streams and closes the
connection.  A failure before the run starts (no driver, a camera that does not open) is a
:class:`StartError` with one line; nothing was armed then.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from eddy_gym.policy import EnvSpec
from eddy_gym.sensing.cameras import PinholeCamera
from eddy_gym.tasks.trajectories import Trajectory
from hardware_bridge.cameras import CameraError, CameraStream, stop_streams
from hardware_bridge.driver import CoilDriver, DriverError
from hardware_bridge.localization import Localizer
from hardware_bridge.runner import RigSystem, Rollout, RolloutConfig, RolloutResult
from hardware_bridge.status_line import RolloutStatus
from hardware_bridge.telemetry_log import DetectionWriter, TelemetryWriter
from hardware_bridge.transport import DriverAddress, TransportError, open_transport

__all__ = ["run_rollout", "StartError", "detection_log_path"]


class StartError(RuntimeError):
    """The rollout could not start (driver or camera); nothing was armed."""


def run_rollout(
    policy: Any,
    spec: EnvSpec,
    system: RigSystem,
    trajectory: Trajectory,
    driver: str | DriverAddress,
    cameras: Sequence[PinholeCamera],
    log: str | Path,
    config: RolloutConfig,
    stop_requested: Callable[[], int | None] | None = None,
    reply_timeout: float = 0.25,
    camera_timeout: float = 1.0,
    before_run: Callable[[Rollout], None] | None = None,
    on_update: Callable[[RolloutStatus], object] | None = None,
) -> tuple[RolloutResult, Rollout]:
    """Run ``policy`` on the rig at ``driver`` with ``cameras``, logging to ``log`` (CSV).

    :param before_run: called with the ready :class:`Rollout` just before it runs (e.g. to write a sidecar)
    :param on_update: called with a :class:`RolloutStatus` after every control update (a status line)
    :raises StartError: the driver or a camera could not be opened
    :raises ValueError: ``config`` does not fit the system (its hold currents); nothing was armed
    """
    streams: list[CameraStream] = []
    coil_driver: CoilDriver | None = None
    try:
        coil_driver = CoilDriver(open_transport(driver), system.n_coils, timeout=reply_timeout)
        for cam in cameras:
            streams.append(CameraStream(cam, timeout=camera_timeout).start())
    except (TransportError, CameraError, DriverError) as exc:
        stop_streams(streams)
        if coil_driver is not None:
            coil_driver.close()
        raise StartError(str(exc)) from None
    try:
        telemetry = TelemetryWriter(log, system.n_coils, len(cameras))
        detections = DetectionWriter(detection_log_path(log))
        rollout = Rollout(
            policy,
            spec,
            system,
            trajectory,
            coil_driver,
            streams,
            Localizer(cameras, system.workspace, sync_window=config.sync_window),
            telemetry,
            config,
            stop_requested,
            detections,
            on_update=on_update,
        )
        if before_run is not None:
            before_run(rollout)
        return rollout.run(), rollout
    finally:
        stop_streams(streams)
        coil_driver.close()


def detection_log_path(log: str | Path) -> Path:
    """Where the detection log of telemetry ``log`` goes: ``run.csv`` -> ``run-detections.csv``."""
    p = Path(log)
    return p.with_name(p.stem + "-detections.csv")
