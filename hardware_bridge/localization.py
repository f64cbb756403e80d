"""From per-camera detections to one position: DLT triangulation with outlier rejection.

Each control update takes every camera's newest detection that arrived within ``max_age``
(s), triangulates them with :func:`eddy_gym.sensing.cameras.triangulate` (the simulator's code) and
checks the result: every view must reproject within ``max_reprojection_px`` of its
detection and the point must lie inside the workspace (with a margin).  With three or more
views, one inconsistent view (a reflection, a bubble) is dropped and the rest retried; a fix
needs at least two consistent views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.sensing.cameras import PinholeCamera, project, triangulate
from hardware_bridge.cameras import FrameResult

__all__ = ["Localizer", "Fix"]


@dataclass(frozen=True)
class Fix:
    """One update's measurement: ``position`` (m, NaN if none), whether it is ``new`` (a camera
    delivered a frame since the last update), ``used`` views, the mean arrival time (s,
    monotonic) of the frames used, and the largest reprojection error (px)."""

    position: NDArray[np.float64]
    ok: bool
    new: bool
    used: NDArray[np.bool_]
    t: float
    reprojection_px: float


class Localizer:
    """Triangulates the sphere from a camera list.

    :param cameras: calibrated cameras, in the order their results are given
    :param workspace: (3, 2) box (m); fixes outside it by more than ``margin`` (m) are rejected
    """

    def __init__(
        self,
        cameras: Sequence[PinholeCamera],
        workspace: ArrayLike,
        max_reprojection_px: float = 4.0,
        max_age: float = 0.1,
        margin: float = 0.01,
    ) -> None:
        self.projections = np.stack([c.projection for c in cameras])
        self.workspace = np.asarray(workspace, dtype=float)
        self.max_reprojection_px = float(max_reprojection_px)
        self.max_age = float(max_age)
        self.margin = float(margin)
        self._seen = np.zeros(len(cameras), dtype=np.int64)
        self.rejected = 0

    def locate_pixels(
        self, pixels: ArrayLike, valid: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], float]:
        """Position (m), the views kept, and their largest reprojection error (px), from (C, 2) pixels."""
        px = np.asarray(pixels, dtype=float)
        use = np.asarray(valid, dtype=bool) & np.all(np.isfinite(px), axis=1)
        best: tuple[NDArray[np.float64], NDArray[np.bool_], float] = (np.full(3, np.nan), np.zeros_like(use), np.inf)
        for subset in _subsets(use):
            point, ok = triangulate(self.projections, px, subset)
            if not ok:
                continue
            uv, depth = project(self.projections, point[None, :])
            err = np.linalg.norm(uv - px, axis=1)
            worst = float(np.max(np.where(subset, err, 0.0)))
            if np.any(depth[subset] <= 0) or worst > self.max_reprojection_px or not self._inside(point):
                continue
            if subset.sum() > best[1].sum() or (subset.sum() == best[1].sum() and worst < best[2]):
                best = (point, subset.copy(), worst)
            if subset.sum() == use.sum():
                break  # all views agree: nothing to drop
        return best

    def _inside(self, p: NDArray[np.float64]) -> bool:
        return bool(np.all(p >= self.workspace[:, 0] - self.margin) and np.all(p <= self.workspace[:, 1] + self.margin))

    def update(self, results: Sequence[FrameResult | None], now: float) -> Fix:
        """This update's fix from each camera's newest result (None: no frame yet)."""
        n = len(results)
        px = np.full((n, 2), np.nan)
        fresh = np.zeros(n, dtype=bool)
        times = np.full(n, np.nan)
        new = False
        for k, r in enumerate(results):
            if r is None:
                continue
            if r.index > self._seen[k]:
                new = True
                self._seen[k] = r.index
            if r.detection.found and now - r.t <= self.max_age:
                px[k] = (r.detection.u, r.detection.v)
                fresh[k] = True
                times[k] = r.t
        if not new:
            return Fix(np.full(3, np.nan), False, False, np.zeros(n, dtype=bool), float("nan"), float("nan"))
        point, used, worst = self.locate_pixels(px, fresh)
        ok = bool(used.sum() >= 2)
        if not ok and fresh.sum() >= 2:
            self.rejected += 1
        t = float(np.mean(times[used])) if ok else float("nan")
        return Fix(point if ok else np.full(3, np.nan), ok, True, used, t, worst if ok else float("nan"))


def _subsets(use: NDArray[np.bool_]) -> list[NDArray[np.bool_]]:
    """All views, then (with three or more) each leave-one-out subset."""
    out = [use.copy()]
    idx = np.nonzero(use)[0]
    if len(idx) >= 3:
        for k in idx:
            s = use.copy()
            s[k] = False
            out.append(s)
    return out
