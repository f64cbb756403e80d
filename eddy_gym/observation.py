"""The one observation builder, shared by the environments and the hardware bridge.

A policy sees only what a real controller sees: camera measurements (with
their latency, dropouts and outliers), the reference, and its own last
commanded currents.  The layout is named, so policies and the bridge decode
observations the same way.  All entries are normalised (dimensionless) and
clipped to [-10, 10]; :meth:`ObservationLayout.decode` returns SI values.

| name | size | meaning | scale |
| --- | --- | --- | --- |
| ``meas_pos`` | 3 | last valid measured position minus the workspace centre | 25 mm |
| ``meas_vel`` | 3 | velocity from the last two valid measurements | 10 mm/s |
| ``pos_error`` | 3 | reference minus measured position | 10 mm |
| ``ref_pos`` | 3 | reference position minus the workspace centre | 25 mm |
| ``ref_vel`` | 3 | reference velocity | 10 mm/s |
| ``currents`` | n | last commanded currents | current limit |
| ``meas_age`` | 1 | time since the last valid measurement (its capture latency excluded) | 1 s |
| ``meas_fresh`` | 1 | 1 if a new valid measurement arrived this update, else 0 | 1 |
| ``time`` | 1 | time since the episode start | 100 s |
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numba import njit
from numpy.typing import NDArray

__all__ = ["ObservationLayout", "MeasurementTracker", "OBS_CLIP"]

OBS_CLIP = 10.0
POSITION_SCALE = 0.025
VELOCITY_SCALE = 0.01
ERROR_SCALE = 0.01
AGE_SCALE = 1.0
TIME_SCALE = 100.0


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of the flat observation vector for a system with ``n_coils`` coils.

    :param n_coils: number of coils
    :param centre: workspace centre (m), subtracted from positions
    :param current_limit: current scale (A)
    """

    n_coils: int
    centre: NDArray[np.float64]
    current_limit: float

    @property
    def fields(self) -> list[tuple[str, int, float]]:
        """(name, size, scale) in order."""
        return [
            ("meas_pos", 3, POSITION_SCALE),
            ("meas_vel", 3, VELOCITY_SCALE),
            ("pos_error", 3, ERROR_SCALE),
            ("ref_pos", 3, POSITION_SCALE),
            ("ref_vel", 3, VELOCITY_SCALE),
            ("currents", self.n_coils, self.current_limit),
            ("meas_age", 1, AGE_SCALE),
            ("meas_fresh", 1, 1.0),
            ("time", 1, TIME_SCALE),
        ]

    @functools.cached_property
    def slices(self) -> dict[str, slice]:
        """Name -> slice of the flat observation."""
        out, k = {}, 0
        for name, size, _ in self.fields:
            out[name] = slice(k, k + size)
            k += size
        return out

    @functools.cached_property
    def size(self) -> int:
        """Length of the flat observation."""
        return sum(size for _, size, _ in self.fields)

    def space(self) -> spaces.Box:
        return spaces.Box(-OBS_CLIP, OBS_CLIP, (self.size,), np.float32)

    def build(
        self,
        meas_pos: NDArray[np.float64],
        meas_vel: NDArray[np.float64],
        ref_pos: NDArray[np.float64],
        ref_vel: NDArray[np.float64],
        currents: NDArray[np.float64],
        meas_age: NDArray[np.float64],
        meas_fresh: NDArray[np.bool_],
        time: NDArray[np.float64],
    ) -> NDArray[np.float32]:
        """Observations (N, size) float32 from SI inputs with leading dimension N."""
        out = np.empty((len(time), self.size), dtype=np.float32)
        _build(
            out,
            self.centre,
            self.current_limit,
            meas_pos,
            meas_vel,
            ref_pos,
            ref_vel,
            currents,
            meas_age,
            meas_fresh,
            time,
        )
        return out

    def decode(self, obs: NDArray[np.floating]) -> dict[str, NDArray[np.float64]]:
        """SI values by name from observations (..., size): positions absolute (m), currents (A)."""
        o = np.asarray(obs, dtype=float)
        if o.shape[-1] != self.size:
            raise ValueError(f"observation must end in size {self.size}, got shape {o.shape}")
        out = {}
        for (name, _, scale), sl in zip(self.fields, self.slices.values()):
            value = o[..., sl] * scale
            if name in ("meas_pos", "ref_pos"):
                value = value + self.centre
            if name in ("meas_age", "meas_fresh", "time"):
                value = value[..., 0]
            out[name] = value
        return out


@njit(cache=True)
def _build(
    out, centre, limit, meas_pos, meas_vel, ref_pos, ref_vel, currents, meas_age, meas_fresh, time
):  # pragma: no cover
    """Fill ``out`` (N, size) in the order of :attr:`ObservationLayout.fields`, clipped to +-OBS_CLIP.

    Compiled: as numpy calls this cost ~15 us per single-env step (docs/benchmarks.md).
    """
    n_coil = currents.shape[1]
    for e in range(out.shape[0]):
        row = np.empty(out.shape[1])
        for j in range(3):
            row[j] = (meas_pos[e, j] - centre[j]) / POSITION_SCALE
            row[3 + j] = meas_vel[e, j] / VELOCITY_SCALE
            row[6 + j] = (ref_pos[e, j] - meas_pos[e, j]) / ERROR_SCALE
            row[9 + j] = (ref_pos[e, j] - centre[j]) / POSITION_SCALE
            row[12 + j] = ref_vel[e, j] / VELOCITY_SCALE
        for j in range(n_coil):
            row[15 + j] = currents[e, j] / limit
        row[15 + n_coil] = meas_age[e] / AGE_SCALE
        row[16 + n_coil] = 1.0 if meas_fresh[e] else 0.0
        row[17 + n_coil] = time[e] / TIME_SCALE
        for j in range(out.shape[1]):
            out[e, j] = min(max(row[j], -OBS_CLIP), OBS_CLIP)


class MeasurementTracker:
    """Holds the last valid measurement per trial and derives velocity and age from it.

    The bridge feeds it each control update's (possibly missing) triangulated
    position; the simulation's compiled step does the same update on these
    arrays (:mod:`eddy_gym.envs.step_kernel`, tested equal).
    """

    def __init__(self, n: int) -> None:
        self.last = np.zeros((n, 3))
        self.last_t = np.zeros(n)
        self.vel = np.zeros((n, 3))
        self.age = np.zeros(n)
        self.fresh = np.zeros(n, dtype=bool)

    def reset(
        self,
        mask: NDArray[np.bool_],
        position: NDArray[np.float64],
        valid: bool | NDArray[np.bool_] = True,
        t: float = 0.0,
    ) -> None:
        """Start trials in ``mask`` at rest from a position (m) seen (``valid``) or assumed."""
        self.last[mask] = position
        self.last_t[mask] = t
        self.vel[mask] = 0.0
        self.age[mask] = 0.0
        self.fresh[mask] = valid

    def update(
        self, t: float | NDArray[np.float64], measured: NDArray[np.float64], valid: NDArray[np.bool_]
    ) -> NDArray[np.bool_]:
        """Record this update's measurements (N, 3) arriving at time ``t`` (s); returns ``fresh``."""
        t = np.broadcast_to(np.asarray(t, dtype=float), valid.shape)
        fresh = valid & np.all(np.isfinite(measured), axis=1)
        dt = t - self.last_t
        vel = (measured - self.last) / np.where(dt > 0, dt, 1.0)[:, None]
        self.vel = np.where(fresh[:, None], np.where((dt > 0)[:, None], vel, 0.0), self.vel)
        self.last = np.where(fresh[:, None], measured, self.last)
        self.last_t = np.where(fresh, t, self.last_t)
        self.age = t - self.last_t
        self.fresh = fresh
        return fresh
