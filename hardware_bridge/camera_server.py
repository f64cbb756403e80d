"""The emulator's cameras: rendered frames served as MJPEG over HTTP on 127.0.0.1.

One render thread draws every camera's view of the plant's sphere at ``fps`` (all cameras
from the same instant, as with hardware-triggered cameras), JPEG-encodes them and hands
them to the HTTP clients.  ``http://127.0.0.1:PORT/cam{k}.mjpg`` is a
``multipart/x-mixed-replace`` stream that ``cv2.VideoCapture`` reads like an IP camera;
a client that falls behind gets the newest frame, never a backlog.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
from numpy.typing import NDArray

from eddy_gym.sensing import FRAME_RATE_HZ
from eddy_gym.sensing.cameras import PinholeCamera
from hardware_bridge.image_effects import ImageEffects
from hardware_bridge.rendering import SphereRenderer

__all__ = ["CameraServer"]

_BOUNDARY = b"eddygymframe"


class _Handler(BaseHTTPRequestHandler):
    server: _HttpServer

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - the base class's name
        pass

    def do_GET(self) -> None:
        owner = self.server.owner
        name = self.path.lstrip("/").removesuffix(".mjpg")
        if name not in owner.names:
            self.send_error(404, f"no camera {name!r}; cameras: {owner.names}")
            return
        k = owner.names.index(name)
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={_BOUNDARY.decode()}")
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        seen = -1
        while not owner.stopping:
            jpeg, index = owner.wait_frame(k, seen, timeout=1.0)
            if jpeg is None:
                continue
            seen = index
            part = b"--" + _BOUNDARY + b"\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(jpeg)
            try:
                self.wfile.write(part + jpeg + b"\r\n")
                self.wfile.flush()
            except OSError:
                return


class _HttpServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    owner: CameraServer


class CameraServer:
    """Renders and serves the cameras' streams.

    :param cameras: the emulated cameras (their projections and sizes)
    :param sphere: returns the sphere's true position (m) and radius (m) now
    :param fps: frame rate (Hz); :param seed: seeds backgrounds and noise; :param quality: JPEG quality
    :param effects: lens distortion, motion blur and bubbles (:class:`~hardware_bridge.image_effects.ImageEffects`)
    """

    def __init__(
        self,
        cameras: Sequence[PinholeCamera],
        sphere: Callable[[], tuple[NDArray[np.float64], float]],
        fps: float = FRAME_RATE_HZ,
        seed: int = 0,
        quality: int = 90,
        port: int = 0,
        effects: ImageEffects | None = None,
    ) -> None:
        rngs = np.random.default_rng(seed).spawn(len(cameras))
        self.renderers = [SphereRenderer(c, r, effects=effects) for c, r in zip(cameras, rngs)]
        self._last: tuple[float, NDArray[np.float64]] | None = None  # the previous frame's time and position
        self.names = [c.name for c in cameras]
        self.sphere = sphere
        self.period = 1.0 / float(fps)
        self.quality = int(quality)
        self.stopping = False
        self._cond = threading.Condition()
        self._frames: list[bytes | None] = [None] * len(cameras)
        self.index = 0
        self.render_s: list[float] = []
        self.http = _HttpServer(("127.0.0.1", port), _Handler)
        self.http.owner = self
        self._threads: list[threading.Thread] = []

    @property
    def port(self) -> int:
        return int(self.http.server_address[1])

    def url(self, k: int) -> str:
        return f"http://127.0.0.1:{self.port}/{self.names[k]}.mjpg"

    def wait_frame(self, k: int, seen: int, timeout: float) -> tuple[bytes | None, int]:
        """The newest frame of camera ``k`` once it is newer than ``seen``."""
        with self._cond:
            self._cond.wait_for(lambda: self.index > seen or self.stopping, timeout)
            return (self._frames[k], self.index) if self.index > seen else (None, seen)

    def render_once(self) -> list[NDArray[np.uint8]]:
        """Every camera's image of the sphere as it is now (moving as since the previous frame, for the blur)."""
        pos, radius = self.sphere()
        now = time.monotonic()
        vel = None
        if self._last is not None and now > self._last[0]:
            vel = (pos - self._last[1]) / (now - self._last[0])
        self._last = (now, np.asarray(pos, dtype=float).copy())
        return [r.render(pos, radius, vel) for r in self.renderers]

    def _render_loop(self) -> None:
        params = [cv2.IMWRITE_JPEG_QUALITY, self.quality]
        next_t = time.monotonic()
        while not self.stopping:
            t0 = time.perf_counter()
            images = self.render_once()
            jpegs: list[bytes | None] = [cv2.imencode(".jpg", img, params)[1].tobytes() for img in images]
            with self._cond:
                self._frames = jpegs
                self.index += 1
                self._cond.notify_all()
            if len(self.render_s) < 100000:
                self.render_s.append(time.perf_counter() - t0)
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()  # fell behind: do not burst to catch up

    def start(self) -> CameraServer:
        for target in (self._render_loop, self.http.serve_forever):
            th = threading.Thread(target=target, daemon=True, name="emulated-cameras")
            th.start()
            self._threads.append(th)
        return self

    def stop(self) -> None:
        self.stopping = True
        with self._cond:
            self._cond.notify_all()
        if self._threads:  # shutdown() waits for serve_forever: only if it runs
            self.http.shutdown()
            self._threads = []
        self.http.server_close()
