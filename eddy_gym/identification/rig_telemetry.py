"""The input of identification: a trial's telemetry as a rig records it, checked, with the rows
that carry a new, plausible measurement (SI units)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter

from eddy_gym.evaluation.telemetry import read_telemetry

__all__ = [
    "MIN_DURATION_S",
    "MIN_VALID_FRACTION",
    "OUTLIER_SIGMA",
    "MEDIAN_SAMPLES",
    "load_rig_telemetry",
    "check_telemetry",
    "fresh_measurements",
    "drop_outliers",
]

MIN_DURATION_S = 20.0
"""Shortest trial identified (s): the force scale and weight separate only over many windows."""
MIN_VALID_FRACTION = 1.0 / 3.0
"""Least fraction of rows with a new valid measurement (a rig's cameras may run slower than its
control loop, or a loaded machine may deliver late frames)."""
OUTLIER_SIGMA = 6.0
"""Measurements and residuals further than this many robust standard deviations are dropped."""
MEDIAN_SAMPLES = 31
"""Length of the running median the measurement outliers are found against (samples; about 1 s
at 30 Hz): bursts of up to 15 displaced frames, as bubbles give, stay outliers against it."""

_XYZ = ("x", "y", "z")


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def load_rig_telemetry(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Read a telemetry CSV keeping only what a rig records (no ``true_*`` columns).

    Returns the arrays of :func:`eddy_gym.evaluation.telemetry.read_telemetry` without ``pos`` and
    ``weight``, plus ``has_ref`` and ``has_latency`` flags (0-d arrays) and, for a hardware-bridge log
    (its ``loop_s`` column), ``fix_t``: the time of the camera fix each row's ``meas_*`` holds, on the
    log's clock (s: ``t + loop_s - latency_s``, the command's time less the fix's age; NaN before the
    first fix). A row carries a new fix where it advances. In a bridge log the commands are moved one
    row later, to the row whose current they drove (as a simulated trial records them).
    :raises ValueError: (one line) not a telemetry CSV, columns missing, cells that are not numbers
    :raises OSError: the file cannot be read
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            loop_col = header.index("loop_s") if header and "loop_s" in header else None
            lengths, loop_cells = [], []  # the loop times too, in this one pass: read_telemetry has no bridge columns
            for k, r in enumerate(reader):
                if r:
                    lengths.append((k, len(r)))
                    if loop_col is not None:
                        loop_cells.append(r[loop_col] if loop_col < len(r) else "")
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(_one_line(f"{path}: not a text CSV ({exc}); allowed: a telemetry CSV")) from None
    if not header:
        raise ValueError(f"{path}: empty file; allowed: a telemetry CSV with columns t, meas_*, i_cmd_*, i_meas_*")
    names = set(header)
    n_cmd = sum(1 for h in names if h.startswith("i_cmd_"))
    n_meas = sum(1 for h in names if h.startswith("i_meas_"))
    required = ["t", *(f"meas_{a}" for a in _XYZ)]
    required += [f"i_cmd_{k}" for k in range(max(n_cmd, 1))] + [f"i_meas_{k}" for k in range(max(n_cmd, 1))]
    missing = [c for c in required if c not in names]
    if missing:
        raise ValueError(
            f"{path}: missing column(s) {', '.join(missing)}; allowed: a telemetry CSV with t, meas_x..z, "
            "i_cmd_0.. and i_meas_0.. (one of each per coil)"
        )
    if n_meas != n_cmd:
        raise ValueError(f"{path}: {n_cmd} i_cmd_* but {n_meas} i_meas_* columns; allowed: one of each per coil")
    if not lengths:
        raise ValueError(f"{path}: no rows of numbers; allowed: at least {MIN_DURATION_S:g} s of telemetry")
    ragged = [(k, m) for k, m in lengths if m != len(header)]
    if ragged:
        k, m = ragged[0]
        raise ValueError(f"{path}: row {k} has {m} cells, the header {len(header)}; allowed: one cell per column")
    try:
        tel = read_telemetry(path)
    except ValueError as exc:
        raise ValueError(
            _one_line(f"{path}: not a telemetry CSV of numbers ({exc}); allowed: numbers (SI) or empty cells")
        ) from None
    tel = {k: v for k, v in tel.items() if k not in ("pos", "weight")}  # the simulator's truth: never used
    tel["has_ref"] = np.array(all(f"ref_{a}" in names for a in _XYZ))
    tel["has_latency"] = np.array("latency_s" in names)
    if loop_col is not None and "latency_s" in names:  # the cells parsed as numbers above (read_telemetry)
        loop = np.array([float(v) if v != "" else np.nan for v in loop_cells], dtype=float)
        tel["fix_t"] = tel["t"] + loop - tel["latency"]
    if loop_col is not None:
        # a bridge row holds the command it sends (acting until the next row) and the current the driver
        # measured as it arrived (the previous command's result); a simulated row holds the command that
        # acted until its time and the current then. One row's shift puts the bridge's log in that form
        tel["i_cmd"] = np.vstack([tel["i_cmd"][:1], tel["i_cmd"][:-1]])
    return tel


def check_telemetry(tel: dict[str, NDArray[np.float64]], n_coils: int, what: str) -> None:
    """Refuse telemetry the fit cannot use, naming the bad value and what is allowed (one line)."""
    t = np.asarray(tel["t"], dtype=float)
    if t.size == 0:
        raise ValueError(f"{what}: no rows of numbers; need at least {MIN_DURATION_S:g} s of telemetry")
    n = tel["i_cmd"].shape[1]
    if n != n_coils:
        raise ValueError(
            f"{what}: the telemetry has {n} coils (i_cmd_0..i_cmd_{n - 1}), the system has {n_coils}; "
            "allowed: a log of the system given"
        )
    bad_t = np.nonzero(~np.isfinite(t))[0]
    if bad_t.size:
        raise ValueError(f"{what}: t is {t[bad_t[0]]!r} at row {bad_t[0]}; allowed: finite times (s)")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise ValueError(f"{what}: t goes from {t[k - 1]!r} to {t[k]!r} s at row {k}; allowed: increasing times")
    for key, prefix in (("i_cmd", "i_cmd_"), ("i_act", "i_meas_")):
        cur = tel[key]
        bad = np.argwhere(~np.isfinite(cur))
        if bad.size:
            row, col = bad[0]
            raise ValueError(
                f"{what}: {prefix}{col} is {cur[row, col]!r} at row {row} (t = {t[row]:g} s); "
                "allowed: finite currents (A)"
            )
    duration = float(t[-1] - t[0])
    if duration < MIN_DURATION_S:
        raise ValueError(
            f"{what}: the trial lasts {duration:.3g} s; allowed: at least {MIN_DURATION_S:g} s of telemetry"
        )
    meas = tel["meas"]
    if np.any(np.isinf(meas)):
        row = int(np.argwhere(np.isinf(meas))[0][0])
        raise ValueError(f"{what}: meas_* is infinite at row {row}; allowed: finite positions (m) or empty cells")


FIX_TIME_RESOLUTION_S = 1e-6
"""Fix times closer than this are one fix (the bridge logs its times to 1 ns)."""


def fresh_measurements(meas: NDArray[np.float64], fix_t: NDArray[np.float64] | None = None) -> NDArray[np.bool_]:
    """Rows whose measurement is new: finite, and a new camera fix.

    With ``fix_t`` (a bridge log's fix times, :func:`load_rig_telemetry`) a fix is new where its time
    advances: a still sample gives the same position from new frames (the same pixels), and that is
    a measurement too. Without it, a new fix is a value that differs from the row before's (logs
    hold the last value between fixes).
    """
    fresh = np.all(np.isfinite(meas), axis=1)
    if fix_t is not None:
        ft = np.asarray(fix_t, dtype=float)
        fresh &= np.isfinite(ft)
        fresh[1:] &= ~(np.abs(ft[1:] - ft[:-1]) < FIX_TIME_RESOLUTION_S)  # NaN before: a first fix is new
        return fresh
    fresh[1:] &= ~np.all(meas[1:] == meas[:-1], axis=1)
    return fresh


def drop_outliers(meas: NDArray[np.float64], fresh: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``fresh`` less the measurements far (> 6 robust sigma, per axis) from a running median of
    :data:`MEDIAN_SAMPLES` measurements, long enough that a burst of up to half as many displaced
    frames (a bubble held on the blob) does not move it."""
    idx = np.nonzero(fresh)[0]
    if idx.size < MEDIAN_SAMPLES:
        return fresh
    mv = meas[idx]
    dev = np.abs(mv - median_filter(mv, size=(MEDIAN_SAMPLES, 1), mode="nearest"))
    sigma = 1.4826 * np.median(dev, axis=0)
    bad = np.any(dev > OUTLIER_SIGMA * np.maximum(sigma, 1e-12), axis=1)
    out = fresh.copy()
    out[idx[bad]] = False
    return out
