"""What a real camera adds to the emulator's images: lens distortion, motion blur, bubbles.

:class:`ImageEffects` is an emulator setting (``eddy-gym emulate --lens-distortion ... --exposure ...
--bubbles ...``), off by default.  :class:`~hardware_bridge.rendering.SphereRenderer` applies it:

* **lens distortion**: the ideal pinhole image is warped by OpenCV's lens model with the given
  coefficients (k1, k2, p1, p2[, k3]); the served camera file carries the same coefficients, so the
  bridge undistorts its detections as it does a real camera's;
* **motion blur**: the sphere is drawn at sub-frame positions over the exposure (``exposure_s``,
  ending at the frame's time) and averaged, so a moving sphere leaves a streak whose centroid is
  where it was at mid-exposure;
* **bubbles**: with probability ``bubble_rate`` per camera and frame, a bright blob of 35-60% of the
  sphere's radius touches the sphere, pulling the detected centroid off (an outlier a consistent
  triangulation must reject).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["ImageEffects", "distortion_maps", "BLUR_SUBFRAMES"]

BLUR_SUBFRAMES = 6
"""Sub-frame positions drawn per blurred frame."""


@dataclass(frozen=True)
class ImageEffects:
    """:param distortion: OpenCV lens coefficients (4, 5, 8, 12 or 14) the emulated lens applies; () none
    :param exposure_s: exposure time (s; 0: sharp)
    :param bubble_rate: probability per camera and frame of a bubble on the sphere (0-1)"""

    distortion: tuple[float, ...] = ()
    exposure_s: float = 0.0
    bubble_rate: float = 0.0

    def __post_init__(self) -> None:
        d = tuple(float(x) for x in self.distortion)
        if len(d) not in (0, 4, 5, 8, 12, 14) or not all(math.isfinite(x) for x in d):
            raise ValueError(f"lens distortion must be 4, 5, 8, 12 or 14 finite OpenCV coefficients, got {list(d)}")
        object.__setattr__(self, "distortion", d)
        if not (math.isfinite(self.exposure_s) and 0.0 <= self.exposure_s <= 0.1):
            raise ValueError(f"exposure must be in [0, 0.1] s, got {self.exposure_s!r}")
        if not (math.isfinite(self.bubble_rate) and 0.0 <= self.bubble_rate <= 1.0):
            raise ValueError(f"bubble rate must be in [0, 1] per frame, got {self.bubble_rate!r}")

    @property
    def active(self) -> bool:
        return bool(self.distortion) or self.exposure_s > 0 or self.bubble_rate > 0


def distortion_maps(
    camera_matrix: NDArray[np.float64], distortion: tuple[float, ...], width: int, height: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """For every pixel of the distorted image, where it lies in the ideal pinhole image (``cv2.remap``'s
    maps, x and y, (height, width) float32): the lens model inverted with ``cv2.undistortPoints``."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    pts = np.stack([x.ravel(), y.ravel()], axis=1).reshape(-1, 1, 2)
    k = np.asarray(camera_matrix, dtype=float)
    ideal = cv2.undistortPoints(pts, k, np.asarray(distortion, dtype=float), P=k).reshape(height, width, 2)
    return ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32)
