"""Camera capture through OpenCV: one thread per camera keeps its latest frame's detection.

``cv2.VideoCapture`` opens the camera file's ``source``: an index (a local camera), a file
or a URL (the emulator serves MJPEG over HTTP).  Each :class:`CameraStream` thread reads
frames as fast as they come, stamps each with the bridge's monotonic clock at arrival, runs
its :class:`~hardware_bridge.detection.BlobDetector` on it, and keeps only the newest
result, so the control loop never waits for a camera and never works on a stale backlog.
A stream that fails to read, or delivers nothing for ``timeout`` s, reports itself lost.

A video *file* is paced at its own frame rate (``CAP_PROP_FPS``; :data:`DEFAULT_FILE_FPS` where
the file does not say): frame k is read no earlier than k / fps after the stream started, as a
camera would deliver it, so a recorded run replays in real time rather than as fast as it
decodes.  Indices and URLs are live and read as they come.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from eddy_gym.sensing.cameras import PinholeCamera
from hardware_bridge.detection import BlobDetector, Detection, DetectorSettings, intrinsics_of, undistort_detection

__all__ = [
    "CameraStream",
    "FrameResult",
    "CameraError",
    "open_capture",
    "stop_streams",
    "is_video_file",
    "DEFAULT_FILE_FPS",
]

DEFAULT_FILE_FPS = 30.0
"""Frame rate a video file is paced at when it does not state one (Hz)."""


def is_video_file(source: str | int) -> bool:
    """Whether a camera ``source`` names a file on disk (not a device index, not a URL)."""
    if isinstance(source, int) or (isinstance(source, str) and source.isdigit()) or "://" in str(source):
        return False
    return Path(source).is_file()


class CameraError(RuntimeError):
    """A camera could not be opened or stopped delivering frames."""


@dataclass(frozen=True)
class FrameResult:
    """One processed frame: its index (from 1), arrival time (s, ``time.monotonic``), the
    detection (undistorted pixels) and the raw (distorted) pixels as detected."""

    index: int
    t: float
    detection: Detection
    raw_u: float
    raw_v: float
    process_s: float


def open_capture(source: str | int, open_timeout_s: float = 3.0, read_timeout_s: float = 1.0) -> Any:
    """A ``cv2.VideoCapture`` for an index, file or URL, with open and read timeouts where supported."""
    src: str | int = (
        int(source) if isinstance(source, int) or (isinstance(source, str) and source.isdigit()) else source
    )
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        int(open_timeout_s * 1000),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        int(read_timeout_s * 1000),
    ]
    cap = cv2.VideoCapture(src, cv2.CAP_ANY, params)
    if not cap.isOpened():
        raise CameraError(f"cannot open camera source {source!r}")
    return cap


class CameraStream:
    """Captures and detects on one camera in a background thread.

    :param camera: the calibrated camera (its ``source`` is opened; ``distortion`` undistorts detections)
    :param settings: detector settings
    :param timeout: no frame for this long (s) means the camera is lost
    """

    def __init__(self, camera: PinholeCamera, settings: DetectorSettings | None = None, timeout: float = 1.0) -> None:
        self.camera = camera
        self.detector = BlobDetector(settings)
        self.timeout = float(timeout)
        self._k = intrinsics_of(camera.projection) if camera.distortion else None
        self._lock = threading.Lock()
        self._latest: FrameResult | None = None
        self._backlog: deque[FrameResult] = deque(maxlen=256)
        self._error: str | None = None
        self._stop = threading.Event()
        self._cap: Any = None
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.started_at = 0.0
        self.fps: float | None = None
        """A video file's pace (Hz); None for a live source, read as its frames come."""

    def start(self) -> CameraStream:
        self._cap = open_capture(self.camera.source)
        if is_video_file(self.camera.source):
            stated = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
            self.fps = stated if 0.0 < stated <= 1000.0 else DEFAULT_FILE_FPS
        self.started_at = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"camera-{self.camera.name}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self._capture()
        except Exception as exc:  # a detection bug must name itself, not look like a silent camera
            with self._lock:
                self._error = f"camera {self.camera.name}: {type(exc).__name__}: {exc}"

    def _capture(self) -> None:
        count = 0
        while not self._stop.is_set():
            if self.fps is not None:  # a file: frame count + 1 is due at count / fps after the start
                wait = self.started_at + count / self.fps - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    return
            try:
                ok, frame = self._cap.read()
            except cv2.error as exc:  # pragma: no cover - backend failure
                ok, frame = False, None
                self._error = f"camera {self.camera.name}: read failed ({exc})"
            t = time.monotonic()
            if not ok or frame is None:
                with self._lock:
                    self._error = self._error or f"camera {self.camera.name} stopped delivering frames"
                return
            t0 = time.perf_counter()
            det = self.detector.detect(frame)
            raw_u, raw_v = det.u, det.v
            det = undistort_detection(det, self._k, self.camera.distortion)
            count += 1
            result = FrameResult(count, t, det, raw_u, raw_v, time.perf_counter() - t0)
            with self._lock:
                self._latest = result
                self._backlog.append(result)
                self.frames = count

    def latest(self) -> FrameResult | None:
        """The newest processed frame, or None before the first."""
        with self._lock:
            return self._latest

    def drain(self) -> list[FrameResult]:
        """Every frame processed since the last call (at most the last 256), oldest first."""
        with self._lock:
            out = list(self._backlog)
            self._backlog.clear()
        return out

    def check(self, now: float | None = None) -> None:
        """Raise :class:`CameraError` if this camera failed or delivered nothing for ``timeout`` s."""
        now = time.monotonic() if now is None else now
        with self._lock:
            error, latest = self._error, self._latest
        if error:
            raise CameraError(error)
        last = latest.t if latest is not None else self.started_at
        if now - last > self.timeout:
            raise CameraError(
                f"camera {self.camera.name} lost: no frame for {now - last:.1f} s (limit {self.timeout:g} s)"
            )

    def request_stop(self) -> None:
        """Ask the thread to end after its current frame (see :func:`stop_streams`)."""
        self._stop.set()

    def stop(self, join_timeout: float = 1.0) -> None:
        """Stop the thread; the capture is released only if the thread ended (a read blocked in
        the backend may not return; releasing under it is unsafe, so it is left to process exit)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(max(join_timeout, 0.0))
            if self._thread.is_alive():
                return
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def stop_streams(streams: list[CameraStream], timeout: float = 1.0) -> None:
    """Stop several streams within one shared ``timeout`` (s), not one timeout each."""
    for s in streams:
        s.request_stop()
    deadline = time.monotonic() + timeout
    for s in streams:
        s.stop(deadline - time.monotonic())
