"""Synthetic camera images of the sphere for the emulator: what a calibrated camera would see.

Each :class:`SphereRenderer` draws, for its camera's 3 x 4 projection, a grey 8-bit image: a
fixed background (a lighting gradient with vignetting and some darker clutter, seeded), the
sphere as a bright disc at the projection of its centre with the radius it subtends, a
highlight toward the top, and fresh sensor noise each frame.  The disc is drawn with
sub-pixel precision (OpenCV's fixed-point ``shift``), so detection errors come from noise,
compression and the pipeline, not from rounding the position to whole pixels.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.sensing.cameras import PinholeCamera, project
from hardware_bridge.detection import intrinsics_of

__all__ = ["SphereRenderer"]

_SHIFT = 4  # fractional bits of the drawing coordinates
_NOISE_BANK = 8


class SphereRenderer:
    """Renders one camera's view.

    :param camera: the camera (its projection and size)
    :param rng: seeded generator for the background and the noise
    :param noise_std: sensor noise (grey levels)
    :param sphere_level: brightness of the sphere (0-255); the background lies around 60-100
    """

    def __init__(
        self, camera: PinholeCamera, rng: np.random.Generator, noise_std: float = 2.0, sphere_level: int = 200
    ) -> None:
        self.camera = camera
        self.sphere_level = int(sphere_level)
        h, w = camera.height, camera.width
        y, x = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((x - w / 2) / w) ** 2 + ((y - h / 2) / h) ** 2
        bg = 95.0 - 30.0 * (y / h) - 60.0 * r2
        for _ in range(12):  # clutter: darker blotches (fittings, tank marks) the detector must ignore
            cx, cy, rad = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(4, 25)
            bg -= 18.0 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * rad**2))
        self.background = np.clip(bg, 0, 255).astype(np.uint8)
        self.noise = [
            np.clip(rng.normal(0.0, noise_std, (h, w)), -127, 127).astype(np.int16) for _ in range(_NOISE_BANK)
        ]
        self.rng = rng
        k = intrinsics_of(camera.projection)
        self.focal = 0.5 * float(abs(k[0, 0]) + abs(k[1, 1]))

    def sphere_circle(self, position: ArrayLike, radius: float) -> tuple[NDArray[np.float64], float, bool]:
        """Pixel centre, pixel radius and visibility of a sphere at ``position`` (m) of ``radius`` (m)."""
        p = np.asarray(position, dtype=float)
        uv, depth = project(self.camera.projection, p)
        if not (depth > 1e-6 and np.all(np.isfinite(uv))):
            return uv, 0.0, False
        dist = float(np.linalg.norm(p - self.camera.center))
        r_px = self.focal * radius / max(np.sqrt(max(dist**2 - radius**2, 1e-12)), 1e-9)
        return uv, r_px, True

    def render(self, position: ArrayLike, radius: float) -> NDArray[np.uint8]:
        """The grey image (height, width) with the sphere at ``position`` (m)."""
        img = self.background.copy()
        uv, r_px, visible = self.sphere_circle(position, radius)
        if visible and r_px > 0.5:
            s = 1 << _SHIFT
            centre = (int(round(uv[0] * s)), int(round(uv[1] * s)))
            cv2.circle(img, centre, int(round(r_px * s)), self.sphere_level, -1, cv2.LINE_AA, _SHIFT)
            hi = (centre[0], int(round((uv[1] - 0.35 * r_px) * s)))
            cv2.circle(img, hi, int(round(0.3 * r_px * s)), min(255, self.sphere_level + 40), -1, cv2.LINE_AA, _SHIFT)
        noise = self.noise[int(self.rng.integers(_NOISE_BANK))]
        return np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)
