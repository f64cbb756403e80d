"""Finding the sphere in one camera's frames: background subtraction, blob detection, a moving window.

The approach the paper's rig uses (image subtraction with blob detection and a moving
window), with OpenCV:

* **Background.**  A per-pixel running average of the grey frame, updated everywhere except
  around the detected sphere (so a sphere that holds still does not fade into it).  Its first
  estimate is a wide median of the first frame, which sees past the sphere because the
  sphere covers a minority of any window that wide.
* **Blob.**  ``|frame - background|`` above ``threshold`` grey levels, opened with a 3 x 3
  kernel to drop speckle; connected components whose area fits the sphere's expected size.
* **Moving window.**  While tracking, only a window around the last detection is searched
  (faster, and blind to distant reflections); after a miss the whole frame is.
* **Centre.**  The centroid of the blob's pixels (px, OpenCV convention: u right, v down,
  origin at the top-left pixel's centre), optionally undistorted with the camera's lens
  coefficients (:func:`undistort_pixels`).

Frames are ``uint8`` grey or BGR arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["DetectorSettings", "BlobDetector", "Detection", "undistort_pixels", "undistort_detection", "intrinsics_of"]


@dataclass(frozen=True)
class DetectorSettings:
    """:param threshold: grey levels above the background that count as sphere
    :param min_area, max_area: accepted blob areas (px^2)
    :param window: half-size of the moving window (px)
    :param learning_rate: background update rate per frame (0-1)
    :param guard: pixels around the blob kept out of the background update"""

    threshold: float = 30.0
    min_area: float = 40.0
    max_area: float = 40000.0
    window: int = 90
    learning_rate: float = 0.05
    guard: int = 12

    def __post_init__(self) -> None:
        if not 0 < self.threshold < 255:
            raise ValueError(f"threshold must be in (0, 255) grey levels, got {self.threshold!r}")
        if not 0 < self.min_area < self.max_area:
            raise ValueError(f"need 0 < min_area < max_area (px^2), got {self.min_area!r}, {self.max_area!r}")
        if not 0 <= self.learning_rate <= 1:
            raise ValueError(f"learning_rate must be in [0, 1], got {self.learning_rate!r}")


@dataclass(frozen=True)
class Detection:
    """The sphere's centre in one frame: pixels (px, undistorted if the camera has lens
    coefficients), its area (px^2) and whether it was found at all."""

    u: float
    v: float
    area: float
    found: bool


MISSED = Detection(float("nan"), float("nan"), 0.0, False)
CLIPPED = Detection(float("nan"), float("nan"), -1.0, False)  # found, but cut by the window edge: search wider


class BlobDetector:
    """Stateful detector for one camera (keeps the background and the moving window)."""

    def __init__(self, settings: DetectorSettings | None = None) -> None:
        self.s = settings or DetectorSettings()
        self.background: NDArray[np.float32] | None = None
        self.last: tuple[float, float] | None = None
        self._kernel = np.ones((3, 3), np.uint8)

    def reset(self) -> None:
        self.background = None
        self.last = None

    def _init_background(self, gray: NDArray[np.uint8]) -> None:
        h, w = gray.shape
        small = cv2.resize(gray, (max(8, w // 4), max(8, h // 4)), interpolation=cv2.INTER_AREA)
        k = max(3, (min(small.shape) // 3) | 1)
        bg = cv2.medianBlur(small, min(k, 255))
        self.background = cv2.resize(bg, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float32)

    def detect(self, frame: NDArray[np.uint8]) -> Detection:
        """The sphere in ``frame`` (and update the background)."""
        gray = frame if frame.ndim == 2 else cast(NDArray[np.uint8], cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
        if self.background is None or self.background.shape != gray.shape:
            self._init_background(gray)
        assert self.background is not None
        h, w = gray.shape
        if self.last is not None:
            cu, cv_ = self.last
            x0, x1 = max(0, int(cu) - self.s.window), min(w, int(cu) + self.s.window + 1)
            y0, y1 = max(0, int(cv_) - self.s.window), min(h, int(cv_) + self.s.window + 1)
        else:
            x0, x1, y0, y1 = 0, w, 0, h
        det = self._find(gray, x0, x1, y0, y1)
        if not det.found and (x1 - x0, y1 - y0) != (w, h):
            det = self._find(gray, 0, w, 0, h)
        if det is CLIPPED:
            det = MISSED
        self._update_background(gray, det)
        self.last = (det.u, det.v) if det.found else None
        return det

    def _find(self, gray: NDArray[np.uint8], x0: int, x1: int, y0: int, y1: int) -> Detection:
        assert self.background is not None
        roi = gray[y0:y1, x0:x1].astype(np.float32)
        diff = cv2.absdiff(roi, self.background[y0:y1, x0:x1])
        mask = (diff > self.s.threshold).astype(np.uint8)
        mask = cast(NDArray[np.uint8], cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel))
        n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        best, best_area = -1, 0.0
        for k in range(1, n):
            area = float(stats[k, cv2.CC_STAT_AREA])
            if self.s.min_area <= area <= self.s.max_area and area > best_area:
                best, best_area = k, area
        if best < 0:
            return MISSED
        x, y, bw, bh = (
            int(stats[best, c]) for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
        )
        h, w = gray.shape
        clipped = (
            (x == 0 and x0 > 0)
            or (y == 0 and y0 > 0)
            or (x + bw == x1 - x0 and x1 < w)
            or (y + bh == y1 - y0 and y1 < h)
        )
        if clipped:  # the blob runs out of the window: only part of it was seen
            return CLIPPED
        cu, cv_ = centroids[best]
        return Detection(float(cu) + x0, float(cv_) + y0, best_area, True)

    def _update_background(self, gray: NDArray[np.uint8], det: Detection) -> None:
        assert self.background is not None
        update = np.full(gray.shape, 255, np.uint8)
        if det.found:
            r = int(np.sqrt(det.area / np.pi)) + self.s.guard
            cv2.circle(update, (int(round(det.u)), int(round(det.v))), r, 0, -1)
        elif self.last is not None:
            return  # a miss right after tracking: the sphere may be there, faint; do not learn it
        cv2.accumulateWeighted(gray.astype(np.float32), self.background, self.s.learning_rate, mask=update)


def intrinsics_of(projection: ArrayLike) -> NDArray[np.float64]:
    """The 3 x 3 intrinsic matrix K of a 3 x 4 projection P = K [R | t] (RQ decomposition), K[2, 2] = 1."""
    p = np.asarray(projection, dtype=float)
    k, _, _, _, _, _, _ = cv2.decomposeProjectionMatrix(p)
    return k / k[2, 2]


def undistort_pixels(pixels: ArrayLike, camera_matrix: ArrayLike, distortion: ArrayLike) -> NDArray[np.float64]:
    """Ideal pinhole pixels (..., 2) from distorted ones, OpenCV's lens model (k1, k2, p1, p2[, k3...])."""
    px = np.asarray(pixels, dtype=float)
    k = np.asarray(camera_matrix, dtype=float)
    pts = px.reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, k, np.asarray(distortion, dtype=float), P=k)
    return cast(NDArray[np.float64], out.reshape(px.shape))


def undistort_detection(detection: Detection, camera_matrix: ArrayLike | None, distortion: ArrayLike) -> Detection:
    """``detection`` with its centre undistorted (:func:`undistort_pixels`); as it is if it was not
    found or the camera has no lens coefficients (``camera_matrix`` None)."""
    if not detection.found or camera_matrix is None:
        return detection
    u, v = undistort_pixels([detection.u, detection.v], camera_matrix, distortion)
    return Detection(float(u), float(v), detection.area, True)
