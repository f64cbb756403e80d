"""The hardware emulator: an emulated coil driver and three emulated cameras, on 127.0.0.1.

:class:`Emulator` puts together an :class:`~hardware_bridge.device_emulator.EmulatedDevice`
(protocol, watchdog, real-time plant), its TCP server, and a
:class:`~hardware_bridge.camera_server.CameraServer` rendering the rig's cameras from the
plant's sphere.  :meth:`Emulator.write_camera_file` writes the camera file (atomically) with
each camera's stream URL as its ``source`` and the driver's URL under ``driver``; its
appearance is the signal that everything is serving.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from eddy_gym.calibration import CoilSystem
from eddy_gym.sensing import FRAME_RATE_HZ
from eddy_gym.sensing.cameras import PinholeCamera, rig_cameras, save_cameras
from eddy_gym.tasks.trajectories import Trajectory
from hardware_bridge.camera_server import CameraServer
from hardware_bridge.device_emulator import DEFAULT_WATCHDOG_S, DeviceServer, EmulatedDevice
from hardware_bridge.image_effects import ImageEffects

__all__ = ["Emulator"]


class Emulator:
    """The emulated rig (use as a context manager, or :meth:`start` / :meth:`stop`).

    :param system: coil system; :param port: driver TCP port (0: any free one)
    :param trajectory: the sample starts at rest at its start point
    :param seed: seeds the plant and the images; :param randomize: domain randomization as in the env
    :param cameras: emulated cameras (default: the simulator's three rig cameras)
    :param fps: camera frame rate (Hz); :param camera_port: HTTP port of the streams (0: any)
    :param plant: ``"nominal"`` or ``"rig"``; :param plant_set: fixed plant parameters (as in the env)
    :param effects: what the cameras' images add (lens distortion, motion blur, bubbles); the camera
        file then carries the lens's distortion coefficients
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        port: int = 0,
        trajectory: str | Trajectory = "cube",
        seed: int = 0,
        randomize: bool | str = False,
        watchdog_s: float = DEFAULT_WATCHDOG_S,
        cameras: list[PinholeCamera] | None = None,
        fps: float = FRAME_RATE_HZ,
        camera_port: int = 0,
        plant: str = "nominal",
        plant_set: dict[str, float] | None = None,
        effects: ImageEffects | None = None,
    ) -> None:
        self.device = EmulatedDevice(system, trajectory, seed, randomize, watchdog_s, plant=plant, plant_set=plant_set)
        ws = self.device.system.workspace
        assert ws is not None  # EmulatedDevice refuses a system without one
        self.cameras = cameras if cameras is not None else rig_cameras(ws)
        self.server = DeviceServer(self.device, port)
        self.effects = effects or ImageEffects()
        self.camera_server = CameraServer(
            self.cameras, self.device.snapshot, fps=fps, seed=seed + 1, port=camera_port, effects=self.effects
        )
        self._started = False

    @property
    def driver_url(self) -> str:
        return f"tcp://127.0.0.1:{self.server.port}"

    def served_cameras(self) -> list[PinholeCamera]:
        """The cameras with their stream URLs as sources."""
        lens = self.effects.distortion
        return [
            PinholeCamera(c.name, c.projection, c.width, c.height, self.camera_server.url(k), lens or c.distortion)
            for k, c in enumerate(self.cameras)
        ]

    def write_camera_file(self, path: str | Path) -> Path:
        """The camera file for the served streams (written atomically), with the driver URL."""
        return save_cameras(self.served_cameras(), path, extra={"driver": self.driver_url})

    def start(self) -> Emulator:
        self.device.start()
        self.server.start()
        self.camera_server.start()
        self._started = True
        return self

    def stop(self) -> None:
        if not self._started:
            return
        self.camera_server.stop()
        self.server.stop()
        self.device.stop()
        self._started = False

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
