"""From per-camera detections to one position: frames grouped by time, DLT triangulation, checks.

Each control update groups one frame per camera by **when the frames arrived**: among the frames
of the last ``max_age`` (s) that found the sample, it takes the group with the most cameras whose
arrival stamps lie within ``sync_window`` (s) of each other and that ends at a frame new since the
last update, the newest such group if several; but the group ending at the newest new frame
whenever it has two views (a camera late for one update must not make the update use the previous
moment's three frames, a period older): unsynchronised cameras combine frames at most the
window apart, never each camera's newest frame whatever its age, and a group never consists of
old frames only.  It triangulates the
group with :func:`eddy_gym.sensing.cameras.triangulate` (the simulator's code) and checks the
result: every view must reproject within ``max_reprojection_px`` of its detection and the point
must lie inside the workspace (with a margin).  With three or more views, one inconsistent view
(a reflection, a bubble) is dropped and the rest retried.

**Two views are not trusted alone.**  Two views always nearly agree on some point (four equations,
three unknowns), also when one of them is miscalibrated.  A two-view fix is accepted only within
``two_view_radius`` + ``max_speed`` x (time since) of the last fix of three or more views; before
the first such fix, or farther from it, it is rejected and counted (:attr:`Localizer.rejected_two_view`).
(A rig with only two cameras trusts its two views: there is nothing to check them against.)

**Fixes never go back in time.**  A camera whose detection runs late delivers a frame that arrived
before frames already used; a group ends only at a frame newer than the last fix's newest frame,
and a fix whose frames' mean time is earlier than the last fix's is not made (both counted in
:attr:`Localizer.stale`): the observer never receives a measurement older than one it has.
A fix carries its frames' arrival times (per camera) and their mean, the time the measurement
stands for (:attr:`Fix.t`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eddy_gym.sensing.cameras import PinholeCamera, project, triangulate
from hardware_bridge.cameras import FrameResult

__all__ = [
    "Localizer",
    "Fix",
    "NOT_REJECTED",
    "REJECTED_CHECKS",
    "REJECTED_TWO_VIEW",
    "REJECTED_PREDICTION",
    "DEFAULT_SYNC_WINDOW",
]

NOT_REJECTED = 0
"""A fix, or no new frames (nothing to judge)."""
REJECTED_CHECKS = 1
"""Two or more views, but no subset reprojected within the limit inside the workspace."""
REJECTED_TWO_VIEW = 2
"""A two-view fix with no fix of three or more views near enough (in space and time)."""
REJECTED_PREDICTION = 3
"""A fix too far from where the policy's estimate (or the measurement history) predicts the sample."""

_RECENT = 8
"""Frames kept per camera for grouping (at 60 fps, 130 ms: more than ``max_age``)."""
DEFAULT_SYNC_WINDOW = 0.025
"""Default sync window (s): three free-running cameras at 30 fps always have one frame each within
two thirds of a period (22 ms) of each other, plus a few ms of arrival jitter."""


@dataclass(frozen=True)
class Fix:
    """One update's measurement: ``position`` (m, NaN if none), whether it is ``new`` (a camera
    delivered a frame since the last update that can make a fix newer than the last one), ``used`` views, ``t`` the mean arrival time (s,
    monotonic) of the frames used (the time the position stands for), the largest reprojection
    error (px), and ``frame_times``, each camera's frame of the group (arrival, s; NaN: none)."""

    position: NDArray[np.float64]
    ok: bool
    new: bool
    used: NDArray[np.bool_]
    t: float
    reprojection_px: float
    frame_times: NDArray[np.float64] | None = None
    frames: tuple[FrameResult | None, ...] = ()
    """Each camera's frame of the group (None: that camera had none)."""
    rejected: int = NOT_REJECTED
    """Why new frames gave no fix: :data:`NOT_REJECTED`, :data:`REJECTED_CHECKS`, :data:`REJECTED_TWO_VIEW`
    (the runner adds :data:`REJECTED_PREDICTION`)."""

    @property
    def views(self) -> int:
        """How many cameras the fix used."""
        return int(np.count_nonzero(self.used))


class Localizer:
    """Triangulates the sphere from a camera list.

    :param cameras: calibrated cameras, in the order their results are given
    :param workspace: (3, 2) box (m); fixes outside it by more than ``margin`` (m) are rejected
    :param max_reprojection_px: largest reprojection error of a view kept (px)
    :param max_age: frames older than this at the update are not used (s)
    :param sync_window: the frames of one fix arrived within this of each other (s)
    :param two_view_radius: a two-view fix must lie this close to the last fix of three or more views (m) ...
    :param max_speed: ... plus this speed (m/s) times the time since it
    :param suspect_px: all views agreeing only this well (px) are checked against leaving one out
    """

    def __init__(
        self,
        cameras: Sequence[PinholeCamera],
        workspace: ArrayLike,
        max_reprojection_px: float = 4.0,
        max_age: float = 0.1,
        margin: float = 0.01,
        sync_window: float = DEFAULT_SYNC_WINDOW,
        two_view_radius: float = 0.002,
        max_speed: float = 0.05,
        suspect_px: float = 1.5,
    ) -> None:
        self.projections = np.stack([c.projection for c in cameras])
        self.workspace = np.asarray(workspace, dtype=float)
        self.max_reprojection_px = float(max_reprojection_px)
        self.max_age = float(max_age)
        self.margin = float(margin)
        for name, v in (("sync_window", sync_window), ("two_view_radius", two_view_radius), ("max_speed", max_speed)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        self.sync_window = float(sync_window)
        self.suspect_px = float(suspect_px)
        self.two_view_radius = float(two_view_radius)
        self.max_speed = float(max_speed)
        self._seen = np.zeros(len(cameras), dtype=np.int64)
        self._recent: list[deque[FrameResult]] = [deque(maxlen=_RECENT) for _ in cameras]
        self._pending: list[list[FrameResult]] = [[] for _ in cameras]
        self.rejected = 0
        """Updates with two or more fresh views whose triangulation failed its checks."""
        self.rejected_two_view = 0
        """Two-view fixes refused: no fix of three or more views yet, or too far from the last one."""
        self.last_full: tuple[NDArray[np.float64], float] | None = None
        """The last fix of three or more views: position (m) and time (s)."""
        self._before_full: tuple[NDArray[np.float64], float] | None = None
        self._last_end = -np.inf  # the newest frame the last fix's group held (s)
        self._last_t = -np.inf  # the last fix's time (s)
        self.stale = 0
        """Updates whose only new frames were older than the last fix's (a camera's detection ran late):
        a fix from them would stand for an earlier moment than the last one, so none is made."""
        self.full_views = min(3, len(cameras))
        """Views a fix needs to be trusted alone: three, or every camera of a rig with fewer."""

    def locate_pixels(
        self, pixels: ArrayLike, valid: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], float]:
        """Position (m), the views kept, and their largest reprojection error (px), from (C, 2) pixels.

        All views, if they reproject within ``max_reprojection_px``; but when their worst view is off by
        more than ``suspect_px`` and leaving one view out reprojects three times better, that subset:
        a bubble on the sphere can pull one view by a few pixels, within the limit, and all views
        together then split the difference (0.7-1.6 mm off)."""
        px = np.asarray(pixels, dtype=float)
        use = np.asarray(valid, dtype=bool) & np.all(np.isfinite(px), axis=1)
        none: tuple[NDArray[np.float64], NDArray[np.bool_], float] = (np.full(3, np.nan), np.zeros_like(use), np.inf)
        every = fewer = none
        for subset in _subsets(use):
            point, ok = triangulate(self.projections, px, subset)
            if not ok:
                continue
            uv, depth = project(self.projections, point[None, :])
            err = np.linalg.norm(uv - px, axis=1)
            worst = float(np.max(np.where(subset, err, 0.0)))
            if np.any(depth[subset] <= 0) or worst > self.max_reprojection_px or not self._inside(point):
                continue
            if subset.sum() == use.sum():
                every = (point, subset.copy(), worst)
                if worst <= self.suspect_px or use.sum() < 3:
                    return every  # all views agree: nothing to drop
            elif worst < fewer[2]:
                fewer = (point, subset.copy(), worst)
        if every[1].any() and not (fewer[1].any() and fewer[2] <= every[2] / 3.0):
            return every
        return fewer

    def _inside(self, p: NDArray[np.float64]) -> bool:
        return bool(np.all(p >= self.workspace[:, 0] - self.margin) and np.all(p <= self.workspace[:, 1] + self.margin))

    def _group(
        self, now: float, anchors: set[float]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[FrameResult | None]]:
        """Each camera's frame of the chosen group: pixels (C, 2), arrival times (C,) (NaN where none), the
        frames.  A group ends at one of ``anchors`` (the frames new at this update: never only old ones)."""
        n = len(self._recent)
        frames = [[r for r in q if r.detection.found and now - r.t <= self.max_age] for q in self._recent]
        px = np.full((n, 2), np.nan)
        times = np.full(n, np.nan)
        best: list[FrameResult | None] = [None] * n
        fresh: list[FrameResult | None] = [None] * n
        best_count = fresh_count = 0
        ordered = sorted(anchors, reverse=True)
        for anchor in ordered:
            group: list[FrameResult | None] = []
            for f in frames:
                inside = [r for r in f if anchor - self.sync_window <= r.t <= anchor]
                group.append(max(inside, key=lambda r: r.t) if inside else None)
            count = sum(g is not None for g in group)
            if count > best_count:  # newest first: a later anchor wins only with more cameras
                best, best_count = group, count
            if anchor == ordered[0]:
                fresh, fresh_count = group, count
        if fresh_count >= 2:  # the newest moment, if it gives a fix: never a frame older for one more view
            best = fresh
        for k, r in enumerate(best):
            if r is not None:
                px[k] = (r.detection.u, r.detection.v)
                times[k] = r.t
        return px, times, best

    def update(self, results: Sequence[FrameResult | Sequence[FrameResult] | None], now: float) -> Fix:
        """This update's fix from each camera's frames since the last update: its newest result, or
        every result since the last call (oldest first), or None (nothing yet).  A frame that arrived
        after ``now`` (s) waits for the next update."""
        n = len(results)
        new = False
        anchors: set[float] = set()
        for k, r in enumerate(results):
            arrived = [*self._pending[k], *(() if r is None else (r,) if isinstance(r, FrameResult) else r)]
            self._pending[k] = [f for f in arrived if f.t > now]  # arrived after this update began: the next one's
            for frame in (f for f in arrived if f.t <= now):
                if frame.index > self._seen[k]:
                    new = True
                    self._seen[k] = frame.index
                    self._recent[k].append(frame)
                    if frame.detection.found and now - frame.t <= self.max_age:
                        anchors.add(frame.t)
        nothing = Fix(np.full(3, np.nan), False, False, np.zeros(n, dtype=bool), float("nan"), float("nan"))
        if not new:
            return nothing
        newer = {a for a in anchors if a > self._last_end}
        if anchors and not newer:
            self.stale += 1
            return nothing
        px, times, frames = self._group(now, newer)
        fresh = np.isfinite(times)
        point, used, worst = self.locate_pixels(px, fresh)
        ok = bool(used.sum() >= 2)
        t = float(np.mean(times[used])) if ok else float("nan")
        if t < self._last_t:  # the views kept are older than the last fix's
            self.stale += 1
            return nothing
        rejected = NOT_REJECTED
        if not ok and fresh.sum() >= 2:
            self.rejected += 1
            rejected = REJECTED_CHECKS
        if ok and used.sum() >= self.full_views:
            self._before_full, self.last_full = self.last_full, (point, t)
        elif ok and not self._near_last_full(point, t):
            ok, rejected = False, REJECTED_TWO_VIEW
            self.rejected_two_view += 1
        if not ok:
            return Fix(
                np.full(3, np.nan), False, True, np.zeros(n, dtype=bool), float("nan"), float("nan"),
                np.full(n, np.nan), tuple(frames), rejected,
            )  # fmt: skip
        self._last_end, self._last_t = float(np.max(times[used])), t
        return Fix(point, True, True, used, t, worst, np.where(used, times, np.nan), tuple(frames))

    def revoke(self, fix: Fix) -> None:
        """The caller rejected ``fix`` (the prediction gate): if it was the last fix of three or more
        views, the one before it anchors two-view fixes again."""
        if fix.views >= self.full_views and self.last_full is not None and self.last_full[1] == fix.t:
            self.last_full = self._before_full

    def _near_last_full(self, point: NDArray[np.float64], t: float) -> bool:
        if self.last_full is None:
            return False
        where, when = self.last_full
        reach = self.two_view_radius + self.max_speed * max(t - when, 0.0)
        return bool(np.linalg.norm(point - where) <= reach)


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
