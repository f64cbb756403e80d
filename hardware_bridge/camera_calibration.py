"""Calibrating a camera by the direct linear transform (DLT) from known 3-D points and their pixels.

:func:`fit_projection` solves for the 3 x 4 projection P with ``[u v 1] ~ P [x y z 1]``:

1. Hartley normalisation (points and pixels centred and scaled to unit RMS distance) so the
   linear system is well conditioned;
2. the DLT: P is the right singular vector of the 2N x 12 system for the smallest singular
   value;
3. refinement of P's 11 degrees of freedom by minimising the reprojection error in pixels
   (``scipy.optimize.least_squares``), starting from the DLT.

At least six points, not all on one plane, are needed.  Pixels given here should be
undistorted (the camera file's ``distortion`` is then applied to raw detections by the bridge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from eddy_gym.sensing.cameras import project

__all__ = ["fit_projection", "ProjectionFit"]


@dataclass(frozen=True)
class ProjectionFit:
    """The fitted projection (3 x 4, scaled so ``||P[2, :3]|| = 1``) and its reprojection errors (px)."""

    projection: NDArray[np.float64]
    residuals_px: NDArray[np.float64]

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_px**2)))

    @property
    def max_px(self) -> float:
        return float(np.max(self.residuals_px))


def _normaliser(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Similarity transform (homogeneous, (d+1) x (d+1)) taking points to zero mean, RMS distance sqrt(d)."""
    d = x.shape[1]
    mean = x.mean(axis=0)
    rms = np.sqrt(np.mean(np.sum((x - mean) ** 2, axis=1)))
    s = np.sqrt(d) / rms if rms > 0 else 1.0
    t = np.eye(d + 1)
    t[:d, :d] *= s
    t[:d, d] = -s * mean
    return t


def fit_projection(points: ArrayLike, pixels: ArrayLike, refine: bool = True) -> ProjectionFit:
    """The camera's projection from world points (N, 3) (m) and their pixels (N, 2) (px).

    :raises ValueError: fewer than 6 points, non-finite values, or points on one plane or line
    """
    x = np.asarray(points, dtype=float)
    uv = np.asarray(pixels, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3 or uv.shape != (len(x), 2):
        raise ValueError(f"need points (N, 3) and pixels (N, 2), got {x.shape} and {uv.shape}")
    if len(x) < 6:
        raise ValueError(f"a DLT calibration needs at least 6 points, got {len(x)}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(uv))):
        raise ValueError("calibration points and pixels must be finite")
    centred = x - x.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[-1] < 1e-6 * sv[0]:
        raise ValueError("the calibration points lie on one plane (or line): a DLT needs points spread in 3-D")
    tx, tu = _normaliser(x), _normaliser(uv)
    xh = (tx @ np.c_[x, np.ones(len(x))].T).T
    uh = (tu @ np.c_[uv, np.ones(len(uv))].T).T
    rows = []
    for (X, Y, Z, W), (u, v, w) in zip(xh, uh):
        p = np.array([X, Y, Z, W])
        rows.append(np.r_[np.zeros(4), -w * p, v * p])
        rows.append(np.r_[w * p, np.zeros(4), -u * p])
    _, _, vt = np.linalg.svd(np.array(rows))
    pn = vt[-1].reshape(3, 4)
    p = np.linalg.inv(tu) @ pn @ tx
    p = _scaled(p, x)
    if refine:

        def residual(flat: NDArray[np.float64]) -> NDArray[np.float64]:
            q = np.r_[flat, p[2, 3]].reshape(3, 4)  # P[2, 3] fixed: removes the scale freedom
            return (project(q, x)[0] - uv).ravel()

        res = least_squares(residual, p.ravel()[:11], method="lm")
        p = _scaled(np.r_[res.x, p[2, 3]].reshape(3, 4), x)
    err = np.linalg.norm(project(p, x)[0] - uv, axis=1)
    return ProjectionFit(p, err)


def _scaled(p: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """P scaled so its third row's direction part has unit norm and the points have positive depth."""
    p = p / np.linalg.norm(p[2, :3])
    depth = x @ p[2, :3] + p[2, 3]
    return -p if np.mean(depth) < 0 else p
