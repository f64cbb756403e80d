"""Reference trajectories (described in docs/env.md): the paper's cube, a hold point, random paths.

A :class:`Trajectory` is a chain of segments between waypoints, each either
straight at constant speed (``"linear"``, the paper's cube) or eased with a
half-cosine velocity profile that starts and ends at rest (``"smooth"``, the
random training paths).  Positions in m, times in s.

* ``cube``: 10 s settle at the workspace centre, then at ~1 mm/s to the corner
  (-5, -5, z_lo) mm, the 10 mm square at z_lo, up to z_hi, the same square at
  z_hi; 109 s in all.  5-coil z_lo/z_hi = 20/30 mm; 4-coil 52/62 mm (the paper's planned-trajectory figure).
* ``hold``: one point (default the workspace centre) for ``duration`` s.
* ``random``: smooth paths through random waypoints inside the workspace.
* ``excite``: the cube with a small sinusoidal dither on each axis (0.3 mm; periods 3, 4 and 5 s),
  an identification trial: the dither makes the sample accelerate in a way the measurement
  noise cannot mimic, which tells the force scale apart from the weight (docs/plant.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Trajectory",
    "cube",
    "hold",
    "random_path",
    "excite",
    "EXCITE_AMPLITUDE",
    "EXCITE_PERIODS",
    "make_trajectory",
    "TRAJECTORIES",
    "CUBE_DURATION",
    "SETTLE_TIME",
]

CUBE_DURATION = 109.0
"""Total duration of the cube trajectory (s), from the paper's planned-trajectory figure."""
SETTLE_TIME = 10.0
"""Settling time at the centre before the path starts (s); metrics skip it."""
EXCITE_AMPLITUDE = 0.3e-3
"""Amplitude of the ``excite`` trajectory's dither on each axis (m)."""
EXCITE_PERIODS = (3.0, 4.0, 5.0)
"""Periods of the ``excite`` trajectory's dither on x, y and z (s)."""
_EXCITE_STEP = 0.05  # s: the dither as straight segments (position error under 1 um at 3 s periods)
_EXCITE_RAMP = 5.0  # s: the dither's amplitude ramps in over this long after the settle
_PROFILES = ("linear", "smooth")


@dataclass(frozen=True)
class Trajectory:
    """Piecewise path through ``waypoints`` (K, 3) (m) reached at ``times`` (K,) (s).

    :param name: label
    :param times: strictly increasing, starting at 0
    :param waypoints: positions (m)
    :param profile: per segment (K - 1), ``"linear"`` or ``"smooth"``
    :param settle: time before which metrics are not computed (s)
    """

    name: str
    times: NDArray[np.float64]
    waypoints: NDArray[np.float64]
    profile: tuple[str, ...]
    settle: float = 0.0

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        w = np.asarray(self.waypoints, dtype=float)
        if t.ndim != 1 or len(t) < 2 or t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ValueError(f"trajectory {self.name!r}: times must start at 0 and increase, got {t[:5]}...")
        if w.shape != (len(t), 3) or not np.all(np.isfinite(w)):
            raise ValueError(f"trajectory {self.name!r}: waypoints must be finite, shape ({len(t)}, 3), got {w.shape}")
        if len(self.profile) != len(t) - 1 or any(p not in _PROFILES for p in self.profile):
            raise ValueError(f"trajectory {self.name!r}: profile needs {len(t) - 1} entries from {_PROFILES}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "waypoints", w)
        object.__setattr__(self, "_smooth", np.array([p == "smooth" for p in self.profile]))

    @property
    def duration(self) -> float:
        """End time (s)."""
        return float(self.times[-1])

    @property
    def start(self) -> NDArray[np.float64]:
        """Position at t = 0 (m)."""
        return self.waypoints[0].copy()

    def sample(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Reference position (..., 3) (m) and velocity (..., 3) (m/s) at times ``t`` (s), held after the end."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        t0, t1 = self.times[k], self.times[k + 1]
        span = t1 - t0
        s = (t - t0) / span
        smooth = self._smooth[k]  # type: ignore[attr-defined]
        h = np.where(smooth, 0.5 * (1.0 - np.cos(np.pi * s)), s)
        dh = np.where(smooth, 0.5 * np.pi * np.sin(np.pi * s), 1.0) / span
        delta = self.waypoints[k + 1] - self.waypoints[k]
        pos = self.waypoints[k] + h[..., None] * delta
        vel = dh[..., None] * delta
        at_end = t >= self.duration
        vel = np.where(at_end[..., None], 0.0, vel)
        return pos, vel

    def position(self, t: ArrayLike) -> NDArray[np.float64]:
        return self.sample(t)[0]

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        return self.sample(t)[1]


def _centre_and_levels(workspace: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, float]:
    centre = workspace.mean(axis=1)
    return centre, centre[2] - 0.005, centre[2] + 0.005


def cube(workspace: ArrayLike, duration: float = CUBE_DURATION, settle: float = SETTLE_TIME) -> Trajectory:
    """The paper's cube in a workspace (3 x 2, m): squares 5 mm below and above the centre.

    For the bundled workspaces that is z = 20/30 mm (5-coil) and 52/62 mm (4-coil).
    The path after settling is 98.7 mm long, run at constant speed so the whole
    trajectory lasts ``duration`` (109 s: 0.997 mm/s).
    """
    ws = np.asarray(workspace, dtype=float)
    c, z_lo, z_hi = _centre_and_levels(ws)
    x0, y0 = c[0] - 0.005, c[1] - 0.005
    x1, y1 = c[0] + 0.005, c[1] + 0.005
    square = lambda z: [(x1, y0, z), (x1, y1, z), (x0, y1, z), (x0, y0, z)]  # noqa: E731
    path = np.array([tuple(c), (x0, y0, z_lo), *square(z_lo), (x0, y0, z_hi), *square(z_hi)])
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    speed = lengths.sum() / (duration - settle)
    times = np.concatenate([[0.0, settle], settle + np.cumsum(lengths) / speed])
    times[-1] = duration  # exact, not 109.00000000000001
    waypoints = np.vstack([c, path])
    return Trajectory("cube", times, waypoints, ("linear",) * (len(times) - 1), settle=settle)


def hold(
    workspace: ArrayLike, point: ArrayLike | None = None, duration: float = 60.0, settle: float = SETTLE_TIME
) -> Trajectory:
    """Hold ``point`` (m; default the workspace centre) for ``duration`` s."""
    ws = np.asarray(workspace, dtype=float)
    p = ws.mean(axis=1) if point is None else np.asarray(point, dtype=float)
    if p.shape != (3,) or np.any(p < ws[:, 0]) or np.any(p > ws[:, 1]):
        raise ValueError(f"hold point {p.tolist()} (m) must lie inside the workspace {ws.tolist()}")
    if not duration > settle:
        raise ValueError(f"duration must exceed the settle time {settle} s, got {duration!r}")
    return Trajectory("hold", np.array([0.0, duration]), np.vstack([p, p]), ("linear",), settle=settle)


def random_path(
    workspace: ArrayLike,
    rng: np.random.Generator,
    duration: float = 60.0,
    margin: float = 0.015,
    speed: tuple[float, float] = (0.5e-3, 3e-3),
    settle: float = 5.0,
) -> Trajectory:
    """Smooth path through random waypoints, for training.

    Starts with ``settle`` s at the centre; waypoints are uniform in the workspace
    shrunk by ``margin`` (m) and reached at random average speeds in ``speed`` (m/s),
    each leg starting and ending at rest.
    """
    ws = np.asarray(workspace, dtype=float)
    lo, hi = ws[:, 0] + margin, ws[:, 1] - margin
    if np.any(lo >= hi):
        raise ValueError(f"margin {margin} m leaves no room in workspace {ws.tolist()}")
    if not duration > settle:
        raise ValueError(f"duration must exceed the settle time {settle} s, got {duration!r}")
    times, points = [0.0, settle], [ws.mean(axis=1)] * 2
    while times[-1] < duration:
        nxt = rng.uniform(lo, hi)
        dist = math.hypot(*(nxt - points[-1]))  # not np.linalg.norm: a vector's norm is a BLAS call
        leg = max(dist / rng.uniform(*speed), 1.0)
        remaining = duration - times[-1]
        if leg > remaining:  # the last leg ends exactly at `duration`, no faster than allowed
            if remaining < 1.0 and len(times) > 2:
                times[-1] = duration  # too short for a leg of its own: stretch the previous one
                break
            nxt = points[-1] + (nxt - points[-1]) * min(1.0, remaining * speed[1] / max(dist, 1e-12))
            leg = remaining
        times.append(times[-1] + leg)
        points.append(nxt)
    times[-1] = duration
    return Trajectory(
        "random", np.array(times), np.array(points), ("linear",) + ("smooth",) * (len(times) - 2), settle=settle
    )


def excite(
    workspace: ArrayLike,
    amplitude: float = EXCITE_AMPLITUDE,
    periods: tuple[float, float, float] = EXCITE_PERIODS,
    duration: float = CUBE_DURATION,
    settle: float = SETTLE_TIME,
) -> Trajectory:
    """The cube plus ``amplitude * sin(2 pi t / period)`` on each axis (m; periods in s, x, y, z),
    ramped in over 5 s after the settle: an identification trial. The dither is drawn as straight
    segments of at most 50 ms and at most a 60th of the shortest period (chord error under 1 um
    at the defaults, about 3 um at the shortest period and the largest amplitude allowed)."""
    if not (isinstance(amplitude, (int, float)) and math.isfinite(amplitude) and 0.0 <= amplitude <= 2e-3):
        raise ValueError(f"excite amplitude must be a number in [0, 2e-3] m, got {amplitude!r}")
    ok = isinstance(periods, (tuple, list)) and len(periods) == 3
    if not (ok and all(isinstance(p, (int, float)) and math.isfinite(p) and p >= 0.5 for p in periods)):
        raise ValueError(f"excite periods must be three periods of at least 0.5 s, got {periods!r}")
    base = cube(workspace, duration, settle)
    step = min(_EXCITE_STEP, min(periods) / 60.0)
    grid = np.linspace(0.0, duration, int(math.ceil(duration / step)) + 1)
    t = np.union1d(grid, base.times)  # the cube's corners stay corners
    t = t[np.concatenate([[True], np.diff(t) > 1e-9])]
    n = len(t) - 1
    ramp = np.clip((t - settle) / _EXCITE_RAMP, 0.0, 1.0)
    dither = amplitude * ramp[:, None] * np.sin(2.0 * np.pi * t[:, None] / np.asarray(periods)[None, :])
    return Trajectory("excite", t, base.position(t) + dither, ("linear",) * n, settle=settle)


TRAJECTORIES: dict[str, Callable[..., Trajectory]] = {
    "cube": cube,
    "hold": hold,
    "random": random_path,
    "excite": excite,
}


def make_trajectory(
    name: str, workspace: ArrayLike, rng: np.random.Generator | None = None, **kwargs: object
) -> Trajectory:
    """A trajectory by name (``cube``, ``hold``, ``random``, ``excite``) for a workspace (3 x 2, m).

    :raises ValueError: for an unknown name, listing the valid ones
    """
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {name!r}; choose one of {sorted(TRAJECTORIES)}")
    if name == "random":
        if rng is None:
            raise ValueError("the 'random' trajectory needs a numpy Generator (rng)")
        return random_path(workspace, rng, **kwargs)  # type: ignore[arg-type]
    return TRAJECTORIES[name](workspace, **kwargs)
