"""Cameras: calibrated pinhole models, DLT triangulation, the camera file, and a detection simulator.

numpy only: the hardware bridge uses the same projection, triangulation and
camera-file code on real images (its OpenCV capture lives in ``hardware_bridge``).

Camera file (YAML, a contract)::

    cameras:
      - name: cam0
        source: 0            # OpenCV index, a file or a URL
        width: 640           # px
        height: 480
        projection: [[...4], [...4], [...4]]   # 3 x 4, world (m) -> homogeneous pixels
        distortion: [k1, k2, p1, p2, k3]      # optional: OpenCV lens coefficients (the bridge undistorts)

Pixels follow the OpenCV convention: u to the right, v down, origin at the top-left pixel.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from eddy_gym.atomic_file import write_text_atomic

__all__ = [
    "PinholeCamera",
    "CameraNoise",
    "triangulate",
    "project",
    "rig_cameras",
    "load_cameras",
    "save_cameras",
    "simulate_detections",
    "CameraArrays",
]


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera.

    :param name: label
    :param projection: 3 x 4 matrix P mapping world points (m) to pixels, ``[u v 1] ~ P [x y z 1]``
    :param width: image width (px)
    :param height: image height (px)
    :param source: where the bridge reads frames from (OpenCV index, file or URL)
    :param distortion: OpenCV lens coefficients (k1, k2, p1, p2[, k3, ...]) of the raw image; empty: none.
        The projection maps to undistorted pixels; the bridge undistorts its detections before
        triangulating (the simulator's cameras have none)
    """

    name: str
    projection: NDArray[np.float64]
    width: int
    height: int
    source: str | int = ""
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        p = np.asarray(self.projection, dtype=float)
        if p.shape != (3, 4) or not np.all(np.isfinite(p)):
            raise ValueError(f"camera {self.name!r}: projection must be a finite 3 x 4 matrix, got shape {p.shape}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera {self.name!r}: width and height must be > 0 px, got {self.width} x {self.height}")
        d = tuple(float(x) for x in self.distortion)
        if len(d) not in (0, 4, 5, 8, 12, 14) or not all(np.isfinite(d)):
            raise ValueError(
                f"camera {self.name!r}: distortion must be 4, 5, 8, 12 or 14 finite OpenCV coefficients, got {list(d)}"
            )
        object.__setattr__(self, "projection", p)
        object.__setattr__(self, "distortion", d)

    @classmethod
    def look_at(
        cls,
        name: str,
        position: ArrayLike,
        target: ArrayLike,
        focal_px: float = 700.0,
        width: int = 640,
        height: int = 480,
        source: str | int = "",
    ) -> PinholeCamera:
        """A camera at ``position`` (m) looking at ``target`` (m), world z up, no distortion."""
        # products written out (no BLAS call): the matrix is the same whatever BLAS kernel numpy uses
        c = np.asarray(position, dtype=float)
        forward = np.asarray(target, dtype=float) - c
        forward /= _norm3(forward)
        up = np.array([0.0, 0.0, 1.0])
        right = np.cross(forward, up)
        if _norm3(right) < 1e-9:
            right = np.array([1.0, 0.0, 0.0])
        right /= _norm3(right)
        down = np.cross(forward, right)
        rot = np.stack([right, down, forward])  # rows: camera x (right), y (down), z (forward)
        k = np.array([[focal_px, 0.0, width / 2.0], [0.0, focal_px, height / 2.0], [0.0, 0.0, 1.0]])
        rt = np.hstack([rot, -(rot[:, 0:1] * c[0] + rot[:, 1:2] * c[1] + rot[:, 2:3] * c[2])])
        p = k[:, 0:1] * rt[0] + k[:, 1:2] * rt[1] + k[:, 2:3] * rt[2]
        return cls(name=name, projection=p, width=width, height=height, source=source)

    @property
    def center(self) -> NDArray[np.float64]:
        """Optical centre in world coordinates (m): the null vector of P."""
        _, _, vt = np.linalg.svd(self.projection)
        h = vt[-1]
        return h[:3] / h[3]

    def project(self, points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Pixels (..., 2) of world points (..., 3) and whether each is in front and inside the image."""
        uv, depth = project(self.projection, points)
        inside = (
            (depth > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < self.width) & (uv[..., 1] >= 0) & (uv[..., 1] < self.height)
        )
        return uv, inside


def _norm3(v: NDArray[np.float64]) -> float:
    """Length of a 3-vector, summed in order (``np.linalg.norm`` of a vector is a BLAS call)."""
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def project(projection: NDArray[np.float64], points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels (..., 2) and homogeneous depth (...) of points (..., 3) through a 3 x 4 projection.

    With a stack of projections (C, 3, 4), points (..., 1, 3) or (..., C, 3) give (..., C, 2).
    """
    x = np.asarray(points, dtype=float)
    if projection.ndim == 3:
        h = np.einsum(
            "cij,...cj->...ci", projection[:, :, :3], np.broadcast_to(x, x.shape[:-2] + (projection.shape[0], 3))
        )
        h = h + projection[:, :, 3]
    else:
        h = x @ projection[:, :3].T + projection[:, 3]
    return h[..., :2] / h[..., 2:3], h[..., 2]


def triangulate(
    projections: NDArray[np.float64], pixels: ArrayLike, valid: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Linear (DLT) triangulation of one point seen by several cameras, batched.

    Each valid view gives two rows ``u P3 - P1`` and ``v P3 - P2`` of a linear
    system ``A [x, 1] = 0``, scaled to unit norm so views weigh equally; the point
    is its least-squares solution (the inhomogeneous DLT: the sphere is never at
    infinity, and the 3 x 3 normal equations are much cheaper than an SVD).

    :param projections: (C, 3, 4) camera matrices
    :param pixels: (..., C, 2) detections (px)
    :param valid: (..., C) which detections to use (default all)
    :return: points (..., 3) (m) and ``ok`` (...): at least two valid views (NaN where not)
    """
    px = np.asarray(pixels, dtype=float)
    n_cam = projections.shape[0]
    if px.shape[-2:] != (n_cam, 2):
        raise ValueError(f"pixels must have shape (..., {n_cam}, 2), got {px.shape}")
    mask = np.ones(px.shape[:-1], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    mask = mask & np.all(np.isfinite(px), axis=-1)
    u = np.where(mask, px[..., 0], 0.0)[..., None]
    v = np.where(mask, px[..., 1], 0.0)[..., None]
    rows_u = u * projections[:, 2, :] - projections[:, 0, :]  # (..., C, 4)
    rows_v = v * projections[:, 2, :] - projections[:, 1, :]
    a = np.concatenate([rows_u, rows_v], axis=-2)  # (..., 2C, 4)
    norms = np.linalg.norm(a, axis=-1, keepdims=True)
    w = np.concatenate([mask, mask], axis=-1)[..., None]
    a = np.where(w, a / np.where(norms > 0, norms, 1.0), 0.0)
    ata = np.einsum("...ki,...kj->...ij", a, a)
    ok = mask.sum(axis=-1) >= 2
    lhs = np.where(ok[..., None, None], ata[..., :3, :3], np.eye(3))
    pts = np.linalg.solve(lhs, -ata[..., :3, 3:4])[..., 0]
    pts = np.where(ok[..., None], pts, np.nan)
    return pts, ok


MAX_LATENCY_FRAMES = 100
"""Longest camera latency the simulator models (frames): every trial keeps a delay line this long."""


@dataclass(frozen=True)
class CameraNoise:
    """Detection errors of the simulated cameras (per camera, per frame).

    :param pixel_std: Gaussian pixel noise (px)
    :param dropout: probability that a camera misses the sphere in a frame
    :param outlier: probability of a gross detection error (a reflection, a bubble)
    :param outlier_std: pixel displacement of an outlier (px)
    :param latency_frames: frames between capture and delivery (one by default, assumed; the
        paper does not state its camera latency)
    """

    pixel_std: float = 0.5
    dropout: float = 0.01
    outlier: float = 0.002
    outlier_std: float = 40.0
    latency_frames: int = 1

    def __post_init__(self) -> None:
        if not self.pixel_std >= 0:
            raise ValueError(f"pixel_std must be >= 0 px, got {self.pixel_std!r}")
        for name in ("dropout", "outlier"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if not 0 <= int(self.latency_frames) <= MAX_LATENCY_FRAMES:
            raise ValueError(f"latency_frames must be in [0, {MAX_LATENCY_FRAMES}], got {self.latency_frames!r}")


def simulate_detections(
    projections: NDArray[np.float64],
    sizes: NDArray[np.float64],
    points: NDArray[np.float64],
    pixel_std: NDArray[np.float64],
    dropout: NDArray[np.float64],
    outlier: NDArray[np.float64],
    outlier_std: NDArray[np.float64],
    uniforms: NDArray[np.float64],
    normals: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Noisy detections of N spheres by C cameras for one frame.

    :param projections: (C, 3, 4); ``sizes``: (C, 2) image width, height (px)
    :param points: (N, 3) true sphere centres (m)
    :param pixel_std, dropout, outlier, outlier_std: (N,) per-env noise settings
    :param uniforms: (N, C, 2) U(0, 1) draws (dropout, outlier)
    :param normals: (N, C, 2) N(0, 1) draws (pixel noise, scaled up for outliers)
    :return: pixels (N, C, 2) and detected (N, C)
    """
    uv, depth = project(projections, points[:, None, :])  # (N, C, 2)
    is_outlier = uniforms[..., 1] < outlier[:, None]
    scale = np.where(is_outlier, outlier_std[:, None], pixel_std[:, None])
    uv = uv + normals * scale[..., None]
    inside = (depth > 0) & np.all((uv >= 0) & (uv < sizes), axis=-1)
    detected = inside & (uniforms[..., 0] >= dropout[:, None])
    return uv, detected


def rig_cameras(workspace: ArrayLike, distance: float = 0.20, elevation_deg: float = 20.0) -> list[PinholeCamera]:
    """Three cameras around the workspace, as on the paper's rig ("Three board-level cameras surround
    the working area"); the layout is assumed: 120 degrees apart, ``distance`` (m) from the workspace
    centre, ``elevation_deg`` above it, 640 x 480 px, 700 px focal length."""
    ws = np.asarray(workspace, dtype=float)
    centre = ws.mean(axis=1)
    cams = []
    el = np.radians(elevation_deg)
    for k, az in enumerate(np.radians([30.0, 150.0, 270.0])):
        offset = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        cams.append(PinholeCamera.look_at(f"cam{k}", centre + offset, centre, source=k))
    return cams


def _fail(origin: str, key: str, problem: str) -> ValueError:
    return ValueError(f"{origin}: {key}: {problem}")


def load_cameras(path: str | Path) -> list[PinholeCamera]:
    """Read a camera file (see the module docstring); errors name the file and key."""
    path = Path(path)
    origin = str(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{origin}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), list) or not doc["cameras"]:
        raise _fail(origin, "cameras", "expected a non-empty list of cameras")
    cams = []
    for k, entry in enumerate(doc["cameras"]):
        key = f"cameras[{k}]"
        if not isinstance(entry, dict):
            raise _fail(origin, key, "expected a mapping")
        missing = [f for f in ("name", "width", "height", "projection") if f not in entry]
        if missing:
            raise _fail(origin, key, f"missing keys {missing}")
        p = np.asarray(entry["projection"], dtype=float) if _is_matrix(entry["projection"]) else None
        if p is None or p.shape != (3, 4) or not np.all(np.isfinite(p)):
            raise _fail(origin, f"{key}.projection", "expected a finite 3 x 4 matrix")
        dist = entry.get("distortion", [])
        if not isinstance(dist, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in dist):
            raise _fail(origin, f"{key}.distortion", "expected a list of numbers (OpenCV lens coefficients)")
        try:
            cams.append(
                PinholeCamera(
                    str(entry["name"]),
                    p,
                    int(entry["width"]),
                    int(entry["height"]),
                    entry.get("source", ""),
                    tuple(dist),
                )
            )
        except (ValueError, TypeError) as exc:
            raise _fail(origin, key, str(exc)) from None
    return cams


def _is_matrix(value: Any) -> bool:
    return isinstance(value, list) and all(
        isinstance(r, list) and all(isinstance(x, (int, float)) for x in r) for r in value
    )


def save_cameras(cameras: Sequence[PinholeCamera], path: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write a camera file atomically; ``extra`` adds top-level keys (the emulator's ``driver`` URL)."""
    doc = {
        "cameras": [
            {
                "name": c.name,
                "source": c.source,
                "width": int(c.width),
                "height": int(c.height),
                "projection": c.projection.tolist(),
                **({"distortion": list(c.distortion)} if c.distortion else {}),
            }
            for c in cameras
        ],
        **dict(extra or {}),
    }
    return write_text_atomic(path, yaml.safe_dump(doc, sort_keys=False))


@dataclass
class CameraArrays:
    """The stacked arrays of a camera list, as the simulator and the bridge use them."""

    projections: NDArray[np.float64]
    sizes: NDArray[np.float64]
    names: list[str] = field(default_factory=list)

    @classmethod
    def of(cls, cameras: Sequence[PinholeCamera]) -> CameraArrays:
        return cls(
            np.stack([c.projection for c in cameras]),
            np.array([[c.width, c.height] for c in cameras], dtype=float),
            [c.name for c in cameras],
        )
