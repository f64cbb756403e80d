"""Trial metrics (a public contract, described in docs/evaluation.md): RMSE, mean power, coil-switching events.

* ``rmse_mm``: RMS over t >= settle (10 s for the cube) of the 3-D distance
  between the true position and the reference, in mm.
* ``mean_power_A2``: the paper's P-bar (its average-power formula), the mean of I.I over all
  control updates of the trial, commanded currents (A^2).
* ``switches``: coil-switching events.  **Detector** (one definition, used both
  online for ``info["coil_switch"]`` (in the env's compiled step) and offline here): at control update k a
  coil is *switching* if some earlier update j within 0.5 s had a current of
  the opposite sign (both non-zero) and ``|I_k - I_j| >= 0.4 * I_max``.  Each
  run of consecutive switching updates is an event; events (of any coil) that
  start within 1 s of the previous event count once.  The paper's definition
  ("large, destabilizing changes in coil current", a clear shift from positive
  to negative) is qualitative; this one counts the events the
  paper marks in its figure of the currents requested during a min-delta trial.  It counts
  any sign change with a swing of at least 40% of the limit within 0.5 s, however small the
  currents: under min-power these are flips of a coil between about +-10 and +-40 A (swings
  of 40-75 A), the events the paper found "much more ambiguous" to identify.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "switch_flags",
    "count_switches",
    "switch_times",
    "rmse_mm",
    "mean_power",
    "SWING_FRACTION",
    "SWING_WINDOW",
    "MERGE_WINDOW",
]

SWING_FRACTION = 0.4
"""Smallest swing (fraction of the current limit) of a switching event."""
SWING_WINDOW = 0.5
"""Time within which the swing must happen (s)."""
MERGE_WINDOW = 1.0
"""Events closer than this (s) count once."""


def _window_steps(dt: float, window: float) -> int:
    return max(1, int(round(window / dt)))


def switch_flags(
    currents: ArrayLike, dt: float, limit: float, fraction: float = SWING_FRACTION, window: float = SWING_WINDOW
) -> NDArray[np.bool_]:
    """Per update and coil, whether the coil is switching (see the module docstring).

    :param currents: commanded currents (T, n) (A), one row per control update
    :param dt: control period (s)
    :param limit: current limit (A)
    :return: (T, n) booleans
    """
    i = np.asarray(currents, dtype=float)
    if i.ndim != 2:
        raise ValueError(f"currents must be (T, n), got shape {i.shape}")
    w = _window_steps(dt, window)
    flags = np.zeros(i.shape, dtype=bool)
    threshold = fraction * limit
    for lag in range(1, min(w, len(i) - 1) + 1):
        now, before = i[lag:], i[:-lag]
        flags[lag:] |= (now * before < 0) & (np.abs(now - before) >= threshold)
    return flags


def switch_times(
    currents: ArrayLike, dt: float, limit: float, merge: float = MERGE_WINDOW, t0: float = 0.0
) -> NDArray[np.float64]:
    """Start times (s) of the coil-switching events, merged within ``merge`` s."""
    flags = cast(NDArray[np.bool_], switch_flags(currents, dt, limit).any(axis=1))
    starts = np.nonzero(flags & ~np.concatenate([[False], flags[:-1]]))[0]
    times: list[float] = []
    last = -np.inf
    for k in starts:
        t = t0 + k * dt
        if not times or t - last > merge:
            times.append(t)
        last = t  # a chain of events each within `merge` of the previous counts once
    return np.array(times)


def count_switches(currents: ArrayLike, dt: float, limit: float, merge: float = MERGE_WINDOW) -> int:
    """Number of coil-switching events in a trial."""
    return int(len(switch_times(currents, dt, limit, merge)))


def rmse_mm(times: ArrayLike, positions: ArrayLike, references: ArrayLike, settle: float) -> float:
    """RMS 3-D tracking error over t >= settle (mm); positions and references (T, 3) in m."""
    t = np.asarray(times, dtype=float)
    err = np.linalg.norm(np.asarray(positions, dtype=float) - np.asarray(references, dtype=float), axis=-1)
    sel = t >= settle - 1e-9
    if not np.any(sel):
        return float("nan")
    return float(np.sqrt(np.mean(err[sel] ** 2)) * 1e3)


def mean_power(currents: ArrayLike) -> float:
    """The paper's P-bar: mean over updates of I.I (A^2), commanded currents (T, n)."""
    i = np.asarray(currents, dtype=float)
    return float(np.mean(np.einsum("ti,ti->t", i, i)))
