"""Synthetic camera images of the sphere for the emulator: what a calibrated camera would see.

Each :class:`SphereRenderer` draws, for its camera's 3 x 4 projection, a grey 8-bit image: a
fixed background (a lighting gradient with vignetting and some darker clutter, seeded), the
sphere as a bright disc at the projection of its centre with the radius it subtends, a
highlight toward the top, and fresh sensor noise each frame.  The disc is drawn with
sub-pixel precision (OpenCV's fixed-point ``shift``), so detection errors come from noise,
compression and the pipeline, not from rounding the position to whole pixels.  With
:class:`~hardware_bridge.image_effects.ImageEffects` it also blurs a moving sphere, adds bubbles and
warps the image through a distorting lens.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.sensing.cameras import PinholeCamera, project
from hardware_bridge.detection import intrinsics_of
from hardware_bridge.image_effects import BLUR_SUBFRAMES, ImageEffects, distortion_maps

__all__ = ["SphereRenderer"]

_SHIFT = 4  # fractional bits of the drawing coordinates
_NOISE_BANK = 8


class SphereRenderer:
    """Renders one camera's view.

    :param camera: the camera (its projection and size)
    :param rng: seeded generator for the background and the noise
    :param noise_std: sensor noise (grey levels)
    :param sphere_level: brightness of the sphere (0-255); the background lies around 60-100
    :param effects: lens distortion, motion blur and bubbles (default none)
    """

    def __init__(
        self,
        camera: PinholeCamera,
        rng: np.random.Generator,
        noise_std: float = 2.0,
        sphere_level: int = 200,
        effects: ImageEffects | None = None,
    ) -> None:
        self.camera = camera
        self.effects = effects or ImageEffects()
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
        self._maps = distortion_maps(k, self.effects.distortion, w, h) if self.effects.distortion else None
        self.bubbles = 0
        """Frames drawn with a bubble so far."""

    def sphere_circle(self, position: ArrayLike, radius: float) -> tuple[NDArray[np.float64], float, bool]:
        """Pixel centre, pixel radius and visibility of a sphere at ``position`` (m) of ``radius`` (m)."""
        p = np.asarray(position, dtype=float)
        uv, depth = project(self.camera.projection, p)
        if not (depth > 1e-6 and np.all(np.isfinite(uv))):
            return uv, 0.0, False
        dist = float(np.linalg.norm(p - self.camera.center))
        r_px = self.focal * radius / max(np.sqrt(max(dist**2 - radius**2, 1e-12)), 1e-9)
        return uv, r_px, True

    def _draw(self, img: NDArray[np.uint8], position: ArrayLike, radius: float) -> tuple[NDArray[np.float64], float]:
        uv, r_px, visible = self.sphere_circle(position, radius)
        if visible and r_px > 0.5:
            s = 1 << _SHIFT
            centre = (int(round(uv[0] * s)), int(round(uv[1] * s)))
            cv2.circle(img, centre, int(round(r_px * s)), self.sphere_level, -1, cv2.LINE_AA, _SHIFT)
            hi = (centre[0], int(round((uv[1] - 0.35 * r_px) * s)))
            cv2.circle(img, hi, int(round(0.3 * r_px * s)), min(255, self.sphere_level + 40), -1, cv2.LINE_AA, _SHIFT)
        return uv, (r_px if visible else 0.0)

    def render(self, position: ArrayLike, radius: float, velocity: ArrayLike | None = None) -> NDArray[np.uint8]:
        """The grey image (height, width) with the sphere at ``position`` (m) at the end of the exposure,
        moving at ``velocity`` (m/s; blurs it when the effects have an exposure)."""
        fx = self.effects
        p = np.asarray(position, dtype=float)
        v = None if velocity is None else np.asarray(velocity, dtype=float)
        if fx.exposure_s > 0 and v is not None and np.all(np.isfinite(v)) and np.any(v != 0):
            acc = np.zeros(self.background.shape, dtype=np.float32)
            for j in range(BLUR_SUBFRAMES):  # sub-frames spread evenly over the exposure
                sub = self.background.copy()
                uv, r_px = self._draw(sub, p - v * fx.exposure_s * (1.0 - (j + 0.5) / BLUR_SUBFRAMES), radius)
                acc += sub
            img = np.clip(np.rint(acc / BLUR_SUBFRAMES), 0, 255).astype(np.uint8)
        else:
            img = self.background.copy()
            uv, r_px = self._draw(img, p, radius)
        if fx.bubble_rate > 0 and r_px > 0.5 and self.rng.random() < fx.bubble_rate:
            angle = self.rng.uniform(0, 2 * np.pi)
            size = self.rng.uniform(0.35, 0.6) * r_px
            at = uv + (r_px + 0.6 * size) * np.array([np.cos(angle), np.sin(angle)])
            s = 1 << _SHIFT
            centre = (int(round(at[0] * s)), int(round(at[1] * s)))
            cv2.circle(img, centre, int(round(size * s)), min(255, self.sphere_level + 20), -1, cv2.LINE_AA, _SHIFT)
            self.bubbles += 1
        if self._maps is not None:
            img = np.asarray(
                cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                dtype=np.uint8,
            )
        noise = self.noise[int(self.rng.integers(_NOISE_BANK))]
        return np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)
