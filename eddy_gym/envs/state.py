"""The simulation's state, grouped: plant, episode parameters, sensors, bookkeeping, constants.

Each group is a numpy structured array with one record per trial (the
constants: one record), so the compiled stages (:mod:`eddy_gym.envs.stages`)
take a handful of named arguments instead of dozens of loose arrays, and a
field is read by name (``plant[e].pos``), never by position.  Python code
reads fields as views: ``sim.plant["pos"]`` is (N, 3).

| group | fields (SI) |
| --- | --- |
| ``plant`` | ``t`` (s), ``k`` (update), ``pos`` (m), ``vel`` (m/s), ``cur`` actual, ``cmd`` commanded, ``target`` coil targets (A), ``force`` (N), ``weight`` true effective weight (N), ``flow`` background flow of the bath (m/s), ``contact``, ``lost`` |
| ``episode`` | drawn at reset: ``weight_nominal``, ``drift_std`` (N), ``radius`` (m), ``mass`` (kg), ``drag_scale``, ``scale`` (force = scale G B), ``lag`` (s), ``slew`` (A/s), ``coupling``, ``src_pos`` (m), ``src_mom`` (T m^3/A), ``pixel_std``, ``outlier_std`` (px), ``dropout``, ``outlier``, ``latency_frames`` (updates), rig plant: ``weight_ramp`` (N/s), ``bias_std`` (px), ``burst_p`` (per frame) |
| ``sensors`` | rig plant: ``bias``, ``burst_off`` (px), ``burst_left`` (frames); ``meas_buf``/``valid_buf`` (the latency delay line), ``delivered`` (m, NaN if none), tracker: ``last`` (m), ``last_t`` (s), ``vel`` (m/s), ``age`` (s), ``fresh`` |
| ``book`` | ``switch_hist`` (A), ``switch_count``, ``switch``, ``reward``, ``terminated``, ``truncated`` |
| ``const`` | ``dt``, ``n_sub``, fluid ``mu``/``rho``, ``box_lo``/``box_hi`` (m), ``drift_decay``, ``switch_threshold`` (A), ``max_steps``, reward weights, ``limit`` (A), ``identity_coupling``, cameras, ``src_coil``, observation offsets and centre, rig plant: ``rig``, ``bias_decay``, ``flow_decay``, ``flow_noise`` (m/s), ``burst_lo``/``burst_hi`` (frames), ``burst_std`` (px) |
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["SimState", "MIN_DELAY_SLOTS", "plant_dtype", "episode_dtype", "sensor_dtype", "book_dtype", "const_dtype"]

MIN_DELAY_SLOTS = 4
"""Fewest slots of a trial's camera delay line.  The compiled stages specialise on the record
layout, so the usual latencies (0-3 frames: nominal, randomized, rig) share one layout and one
compile; a slot beyond a trial's latency is never read, so the padding changes no number."""


def plant_dtype(n_coils: int) -> np.dtype:
    """Record of one trial's true physical state."""
    return np.dtype(
        [
            ("t", "f8"),
            ("k", "i8"),
            ("pos", "f8", (3,)),
            ("vel", "f8", (3,)),
            ("cur", "f8", (n_coils,)),
            ("cmd", "f8", (n_coils,)),
            ("target", "f8", (n_coils,)),
            ("force", "f8", (3,)),
            ("weight", "f8"),
            ("flow", "f8", (3,)),
            ("contact", "b1"),
            ("lost", "b1"),
        ],
        align=True,
    )


def episode_dtype(n_coils: int, n_sources: int) -> np.dtype:
    """Record of one trial's parameters, drawn at reset (true values, unknown to controllers)."""
    return np.dtype(
        [
            ("weight_nominal", "f8"),
            ("drift_std", "f8"),
            ("radius", "f8"),
            ("mass", "f8"),
            ("drag_scale", "f8"),
            ("scale", "f8"),
            ("lag", "f8"),
            ("slew", "f8"),
            ("coupling", "f8", (n_coils, n_coils)),
            ("src_pos", "f8", (n_sources, 3)),
            ("src_mom", "f8", (n_sources, 3)),
            ("pixel_std", "f8"),
            ("dropout", "f8"),
            ("outlier", "f8"),
            ("outlier_std", "f8"),
            ("latency_frames", "i8"),
            ("weight_ramp", "f8"),
            ("bias_std", "f8"),
            ("burst_p", "f8"),
        ],
        align=True,
    )


def sensor_dtype(n_buffer: int, n_cameras: int) -> np.dtype:
    """Record of one trial's camera delay line and measurement tracker, and the rig plant's
    camera errors (correlated pixel bias, outlier bursts)."""
    return np.dtype(
        [
            ("bias", "f8", (n_cameras, 2)),
            ("burst_left", "i8", (n_cameras,)),
            ("burst_off", "f8", (n_cameras, 2)),
            ("meas_buf", "f8", (n_buffer, 3)),
            ("valid_buf", "u1", (n_buffer,)),  # 1 if that frame gave a position (numba has no nested bools)
            ("delivered", "f8", (3,)),
            ("last", "f8", (3,)),
            ("last_t", "f8"),
            ("vel", "f8", (3,)),
            ("age", "f8"),
            ("fresh", "b1"),
        ],
        align=True,
    )


def book_dtype(window: int, n_coils: int) -> np.dtype:
    """Record of one trial's per-update bookkeeping: switch detector and the step's outcome."""
    return np.dtype(
        [
            ("switch_hist", "f8", (window, n_coils)),
            ("switch_count", "i8"),
            ("switch", "b1"),
            ("reward", "f8"),
            ("terminated", "b1"),
            ("truncated", "b1"),
        ],
        align=True,
    )


def const_dtype(n_cameras: int, n_sources: int, n_core_fields: int) -> np.dtype:
    """Record of the constants every stage reads."""
    return np.dtype(
        [
            ("dt", "f8"),
            ("n_sub", "i8"),
            ("mu", "f8"),
            ("rho", "f8"),
            ("box_lo", "f8", (3,)),
            ("box_hi", "f8", (3,)),
            ("drift_decay", "f8"),
            ("switch_threshold", "f8"),
            ("max_steps", "i8"),
            ("w_track", "f8"),
            ("err_scale", "f8"),
            ("err_cap", "f8"),
            ("w_power", "f8"),
            ("w_delta", "f8"),
            ("loss_penalty", "f8"),
            ("loss_horizon", "f8"),
            ("n_i2", "f8"),
            ("limit", "f8"),
            ("identity_coupling", "b1"),
            ("projections", "f8", (n_cameras, 3, 4)),
            ("sizes", "f8", (n_cameras, 2)),
            ("src_coil", "i8", (n_sources,)),
            ("obs_off", "i8", (n_core_fields,)),
            ("centre", "f8", (3,)),
            ("rig", "b1"),
            ("bias_decay", "f8"),
            ("flow_decay", "f8"),
            ("flow_noise", "f8"),
            ("burst_lo", "i8"),
            ("burst_hi", "i8"),
            ("burst_std", "f8"),
        ],
        align=True,
    )


@dataclass
class SimState:
    """The four per-trial groups and the constants, allocated for N trials."""

    plant: NDArray[np.void]
    episode: NDArray[np.void]
    sensors: NDArray[np.void]
    book: NDArray[np.void]
    const: NDArray[np.void]

    @classmethod
    def allocate(
        cls, n: int, n_coils: int, n_sources: int, n_buffer: int, window: int, n_cameras: int, n_core_fields: int
    ) -> SimState:
        sensors = np.zeros(n, sensor_dtype(n_buffer, n_cameras))
        sensors["meas_buf"] = np.nan
        sensors["delivered"] = np.nan
        return cls(
            plant=np.zeros(n, plant_dtype(n_coils)),
            episode=np.zeros(n, episode_dtype(n_coils, n_sources)),
            sensors=sensors,
            book=np.zeros(n, book_dtype(window, n_coils)),
            const=np.zeros(1, const_dtype(n_cameras, n_sources, n_core_fields)),
        )
