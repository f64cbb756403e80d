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

A layout may carry extra named fields after these (for instance a baseline's
force request for a residual agent): :meth:`ObservationLayout.with_extras`.

:class:`Observer` is what a controller outside the simulator runs (the
hardware bridge): fed each update's delivered camera measurement, the
reference and the last commanded currents, it returns exactly the
observation the environment would.  The environment's compiled step
(:mod:`eddy_gym.envs.stages`) is its twin, tested equal.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["ObservationLayout", "ObsField", "Observer", "MeasurementTracker", "OBS_CLIP", "CORE_FIELDS"]

OBS_CLIP = 10.0
POSITION_SCALE = 0.025
VELOCITY_SCALE = 0.01
ERROR_SCALE = 0.01
AGE_SCALE = 1.0
TIME_SCALE = 100.0


@dataclass(frozen=True)
class ObsField:
    """One named slice of the observation: ``size`` entries of SI value / ``scale``.

    :param name: field name
    :param size: number of entries (``0`` in :data:`CORE_FIELDS` means "one per coil")
    :param scale: the SI value that maps to 1.0 (``0`` means "the current limit")
    :param meaning: one line for docs and errors
    """

    name: str
    size: int
    scale: float
    meaning: str = ""


CORE_FIELDS: tuple[ObsField, ...] = (
    ObsField("meas_pos", 3, POSITION_SCALE, "last valid measured position minus the workspace centre (m)"),
    ObsField("meas_vel", 3, VELOCITY_SCALE, "velocity from the last two valid measurements (m/s)"),
    ObsField("pos_error", 3, ERROR_SCALE, "reference minus measured position (m)"),
    ObsField("ref_pos", 3, POSITION_SCALE, "reference position minus the workspace centre (m)"),
    ObsField("ref_vel", 3, VELOCITY_SCALE, "reference velocity (m/s)"),
    ObsField("currents", 0, 0.0, "last commanded currents (A)"),
    ObsField("meas_age", 1, AGE_SCALE, "time since the last valid measurement (s)"),
    ObsField("meas_fresh", 1, 1.0, "1 if a new valid measurement arrived this update"),
    ObsField("time", 1, TIME_SCALE, "time since the episode start (s)"),
)
"""The core fields, in observation order: the one place the order is written."""

_CORE_NAMES = tuple(f.name for f in CORE_FIELDS)
# positions of the core fields in the offsets array the compiled fill reads
_MEAS_POS, _MEAS_VEL, _POS_ERROR, _REF_POS, _REF_VEL, _CURRENTS, _MEAS_AGE, _MEAS_FRESH, _TIME = range(len(CORE_FIELDS))
assert _CORE_NAMES[_TIME] == "time" and _CORE_NAMES[_CURRENTS] == "currents"
_CENTRED = ("meas_pos", "ref_pos")
_SCALAR = ("meas_age", "meas_fresh", "time")


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of the flat observation vector for a system with ``n_coils`` coils.

    :param n_coils: number of coils
    :param centre: workspace centre (m), subtracted from positions
    :param current_limit: current scale (A)
    :param extras: extra fields after the core ones (name, size, scale), filled by whoever adds them
    """

    n_coils: int
    centre: NDArray[np.float64]
    current_limit: float
    extras: tuple[ObsField, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", np.asarray(self.centre, dtype=float).reshape(3))
        names = [f.name for f in self.all_fields]
        if len(set(names)) != len(names):
            raise ValueError(f"observation field names must be unique, got {names}")
        for f in self.extras:
            if int(f.size) < 1 or not (np.isfinite(f.scale) and f.scale > 0):
                raise ValueError(f"extra field {f.name!r}: size must be >= 1 and scale finite and > 0")

    @classmethod
    def of(cls, system: Any) -> ObservationLayout:
        """The core layout of a coil system (its coils, workspace centre and current limit)."""
        return cls(system.n_coils, system.workspace_center, system.current_limit)

    @functools.cached_property
    def all_fields(self) -> tuple[ObsField, ...]:
        """Every field with its concrete size and scale, in order."""
        core = tuple(
            ObsField(f.name, self.n_coils, float(self.current_limit), f.meaning) if f.name == "currents" else f
            for f in CORE_FIELDS
        )
        return core + tuple(self.extras)

    @property
    def fields(self) -> list[tuple[str, int, float]]:
        """(name, size, scale) in order."""
        return [(f.name, f.size, f.scale) for f in self.all_fields]

    @functools.cached_property
    def slices(self) -> dict[str, slice]:
        """Name -> slice of the flat observation."""
        out, k = {}, 0
        for f in self.all_fields:
            out[f.name] = slice(k, k + f.size)
            k += f.size
        return out

    @functools.cached_property
    def size(self) -> int:
        """Length of the flat observation."""
        return sum(f.size for f in self.all_fields)

    @functools.cached_property
    def core_offsets(self) -> NDArray[np.int64]:
        """Start index of each core field, in :data:`CORE_FIELDS` order (what the compiled fill reads)."""
        return np.array([self.slices[name].start for name in _CORE_NAMES], dtype=np.int64)

    def with_extras(self, extras: Sequence[ObsField | tuple[str, int, float]]) -> ObservationLayout:
        """This layout with more fields appended (name, size, scale)."""
        more = tuple(e if isinstance(e, ObsField) else ObsField(*e) for e in extras)
        return ObservationLayout(self.n_coils, self.centre, self.current_limit, self.extras + more)

    def signature(self) -> tuple[tuple[str, int, float], ...]:
        """The fields as (name, size, scale): two layouts with equal signatures and centres read alike."""
        return tuple((name, int(size), float(scale)) for name, size, scale in self.fields)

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
        extras: Mapping[str, ArrayLike] | None = None,
    ) -> NDArray[np.float32]:
        """Observations (N, size) float32 from SI inputs with leading dimension N.

        :param extras: SI values (N, size) of the extra fields by name; missing ones are 0
        """
        n = len(time)
        out = np.zeros((n, self.size), dtype=np.float32)
        f64 = np.float64
        fill_observations(
            out,
            self.core_offsets,
            self.centre,
            float(self.current_limit),
            np.ascontiguousarray(meas_pos, dtype=f64),
            np.ascontiguousarray(meas_vel, dtype=f64),
            np.ascontiguousarray(ref_pos, dtype=f64),
            np.ascontiguousarray(ref_vel, dtype=f64),
            np.ascontiguousarray(currents, dtype=f64),
            np.ascontiguousarray(meas_age, dtype=f64),
            np.ascontiguousarray(meas_fresh, dtype=np.bool_),
            np.ascontiguousarray(time, dtype=f64),
        )
        if extras:
            self.fill_extras(out, extras)
        return out

    def fill_extras(self, out: NDArray[np.float32], extras: Mapping[str, ArrayLike]) -> NDArray[np.float32]:
        """Write extra fields (SI, (N, size) each) into observations ``out`` (N, size), in place."""
        known = {f.name: f for f in self.extras}
        for name, value in extras.items():
            if name not in known:
                raise ValueError(f"unknown extra observation field {name!r}; this layout has {sorted(known)}")
            f = known[name]
            v = np.asarray(value, dtype=float).reshape(out.shape[0], f.size)
            out[:, self.slices[name]] = np.clip(v / f.scale, -OBS_CLIP, OBS_CLIP)
        return out

    def decode(self, obs: NDArray[np.floating]) -> dict[str, NDArray[np.float64]]:
        """SI values by name from observations (..., size): positions absolute (m), currents (A)."""
        o = np.asarray(obs, dtype=float)
        if o.shape[-1] != self.size:
            raise ValueError(f"observation must end in size {self.size}, got shape {o.shape}")
        out = {}
        for f in self.all_fields:
            value = o[..., self.slices[f.name]] * f.scale
            if f.name in _CENTRED:
                value = value + self.centre
            if f.name in _SCALAR:
                value = value[..., 0]
            out[f.name] = value
        return out


@njit(cache=True)
def fill_observation_row(
    row, off, centre, limit, meas_pos, meas_vel, ref_pos, ref_vel, currents, age, fresh, time
):  # pragma: no cover - compiled
    """Fill one observation row (the core fields at offsets ``off``), clipped to +-OBS_CLIP."""
    for j in range(3):
        row[off[_MEAS_POS] + j] = _clip((meas_pos[j] - centre[j]) / POSITION_SCALE)
        row[off[_MEAS_VEL] + j] = _clip(meas_vel[j] / VELOCITY_SCALE)
        row[off[_POS_ERROR] + j] = _clip((ref_pos[j] - meas_pos[j]) / ERROR_SCALE)
        row[off[_REF_POS] + j] = _clip((ref_pos[j] - centre[j]) / POSITION_SCALE)
        row[off[_REF_VEL] + j] = _clip(ref_vel[j] / VELOCITY_SCALE)
    for j in range(currents.shape[0]):
        row[off[_CURRENTS] + j] = _clip(currents[j] / limit)
    row[off[_MEAS_AGE]] = _clip(age / AGE_SCALE)
    row[off[_MEAS_FRESH]] = 1.0 if fresh else 0.0
    row[off[_TIME]] = _clip(time / TIME_SCALE)


@njit(cache=True)
def _clip(x):  # pragma: no cover - compiled
    return min(max(x, -OBS_CLIP), OBS_CLIP)


@njit(cache=True)
def fill_observations(
    out, off, centre, limit, meas_pos, meas_vel, ref_pos, ref_vel, currents, age, fresh, time
):  # pragma: no cover - compiled
    """:func:`fill_observation_row` for every row of ``out`` (N, size)."""
    for e in range(out.shape[0]):
        fill_observation_row(
            out[e], off, centre, limit, meas_pos[e], meas_vel[e], ref_pos[e], ref_vel[e], currents[e],
            age[e], fresh[e], time[e],
        )  # fmt: skip


class MeasurementTracker:
    """Holds the last valid measurement per trial and derives velocity and age from it.

    The numpy reference of the environment's compiled tracker stage
    (:func:`eddy_gym.envs.stages.track`, tested equal), and the state of :class:`Observer`.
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
        self,
        t: float | NDArray[np.float64],
        measured: NDArray[np.float64],
        valid: NDArray[np.bool_],
        measured_at: float | NDArray[np.float64] | None = None,
    ) -> NDArray[np.bool_]:
        """Record this update's measurements (N, 3) at update time ``t`` (s); returns ``fresh``.

        :param measured_at: the time each measurement stands for (s; default ``t``). The velocity is
            the change of position over the change of these times, the age ``t`` minus the last one.
            The environment's measurements stand for their update (its latency is the delivery's);
            the rig's for their frames' arrival, between two updates.
        """
        t = np.broadcast_to(np.asarray(t, dtype=float), valid.shape)
        at = t if measured_at is None else np.broadcast_to(np.asarray(measured_at, dtype=float), valid.shape)
        fresh = valid & np.all(np.isfinite(measured), axis=1) & np.isfinite(at)
        dt = at - self.last_t
        vel = (measured - self.last) / np.where(dt > 0, dt, 1.0)[:, None]
        self.vel = np.where(fresh[:, None], np.where((dt > 0)[:, None], vel, 0.0), self.vel)
        self.last = np.where(fresh[:, None], measured, self.last)
        self.last_t = np.where(fresh, at, self.last_t)
        self.age = t - self.last_t
        self.fresh = fresh
        return fresh


class Observer:
    """The latency-free part of what a controller sees, for one trial (numpy state; the shared compiled row fill).

    What the hardware bridge runs between the cameras and the policy.  Reset
    it with ``t = 0`` and the episode's first measured position, then feed it
    every control update; it returns exactly the environment's observation.

    :param layout: the observation layout (core fields; extras are passed to :meth:`observe`)
    """

    def __init__(self, layout: ObservationLayout) -> None:
        self.layout = layout
        self._tracker = MeasurementTracker(1)
        self._one = np.ones(1, dtype=bool)
        self._started = False

    def reset(self, t: float, position: ArrayLike) -> None:
        """Start at rest at ``position`` (m) at time ``t`` (s)."""
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not np.isfinite(t):
            raise ValueError(
                f"Observer.reset needs a finite time (s) and 3-vector position (m), got {t!r}, {position!r}"
            )
        self._tracker.reset(self._one, p, True, float(t))
        self._started = True

    def observe(
        self,
        t: float,
        measurement: ArrayLike,
        ref_pos: ArrayLike,
        ref_vel: ArrayLike,
        commanded: ArrayLike,
        extras: Mapping[str, ArrayLike] | None = None,
        measured_at: float | None = None,
    ) -> NDArray[np.float32]:
        """The observation (layout.size,) float32 at time ``t`` (s).

        :param measurement: the triangulated position (m) delivered this update, NaN if none
        :param ref_pos, ref_vel: the reference (m, m/s)
        :param commanded: the last commanded currents (A)
        :param extras: SI values of the layout's extra fields
        :param measured_at: the time the measurement stands for (s, on ``t``'s clock; default ``t``): on
            the rig, its frames' arrival. The velocity is taken over these times, the age from them.
        """
        if not self._started:
            raise RuntimeError("call Observer.reset(t, position) before observe()")
        if measured_at is not None and not (np.isfinite(measured_at) and measured_at <= t):
            raise ValueError(f"measured_at must be finite and not after t = {t!r} s, got {measured_at!r}")
        m = np.asarray(measurement, dtype=float).reshape(1, 3)
        tr = self._tracker
        tr.update(float(t), m, np.isfinite(m).all(axis=1), None if measured_at is None else float(measured_at))
        cmd = np.asarray(commanded, dtype=float).reshape(1, self.layout.n_coils)
        return self.layout.build(
            tr.last,
            tr.vel,
            np.asarray(ref_pos, dtype=float).reshape(1, 3),
            np.asarray(ref_vel, dtype=float).reshape(1, 3),
            cmd,
            tr.age,
            tr.fresh,
            np.array([float(t)]),
            extras,
        )[0]

    @property
    def measured_position(self) -> NDArray[np.float64]:
        """The last valid measurement (m)."""
        return self._tracker.last[0].copy()

    @property
    def measured_velocity(self) -> NDArray[np.float64]:
        """The velocity (m/s) between the last two valid measurements."""
        return self._tracker.vel[0].copy()

    @property
    def measured_at(self) -> float:
        """The time (s) the last valid measurement stands for."""
        return float(self._tracker.last_t[0])

    @property
    def measurement_age(self) -> float:
        """Time since the last valid measurement (s)."""
        return float(self._tracker.age[0])
