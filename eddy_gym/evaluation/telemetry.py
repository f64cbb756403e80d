"""Trial telemetry as CSV: one row per control update, SI units.

Columns: ``t`` (s), ``ref_x ref_y ref_z`` (m), ``meas_x..`` (the last valid
triangulated position, held; m), ``est_x..`` (the policy's estimate, empty
where it has none; m), ``i_cmd_0..`` and ``i_meas_0..`` (commanded and actual
currents, A), ``latency_s`` (the age of the measurement in use at the
command, since its capture; s), ``switch`` (the online coil-switch flag), then
the simulator's truth, every column prefixed ``true_``: ``true_x true_y
true_z`` (m) and ``true_weight_N`` (the true effective weight, N).  Dropping
the ``true_*`` columns leaves what a rig records (the switch flag is computed
from the commanded currents alone).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["telemetry_columns", "write_telemetry", "read_telemetry"]

_XYZ = ("x", "y", "z")


def telemetry_columns(n_coils: int) -> list[str]:
    """The CSV header for a system with ``n_coils`` coils."""
    cols = ["t"]
    cols += [f"ref_{a}" for a in _XYZ] + [f"meas_{a}" for a in _XYZ] + [f"est_{a}" for a in _XYZ]
    cols += [f"i_cmd_{k}" for k in range(n_coils)] + [f"i_meas_{k}" for k in range(n_coils)]
    cols += ["latency_s", "switch"] + [f"true_{a}" for a in _XYZ] + ["true_weight_N"]
    return cols


def write_telemetry(tel: dict[str, NDArray[np.float64]], path: Path) -> Path:
    """Write a trial's telemetry arrays (keys t, ref, meas, est, i_cmd, i_act, latency, switch, pos, weight).

    Written to a temporary file beside it and renamed, so a reader never sees half a file.
    """
    n = tel["i_cmd"].shape[1]
    data = np.column_stack(
        [
            tel["t"],
            tel["ref"],
            tel["meas"],
            tel["est"],
            tel["i_cmd"],
            tel["i_act"],
            tel["latency"],
            tel["switch"],
            tel["pos"],
            tel["weight"],
        ]  # fmt: skip
    )
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(telemetry_columns(n))
        w.writerows([["" if np.isnan(v) else repr(round(float(v), 9)) for v in row] for row in data])
    tmp.replace(path)
    return path


def read_telemetry(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Telemetry arrays from a CSV written by :func:`write_telemetry` (or a rig log with its columns).

    Missing ``est_*``, ``latency_s`` or ``true_*`` columns read as NaN.
    :raises ValueError: the file has no ``t`` column or no currents
    """
    path = Path(path)
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        rows = [r for r in reader if r]
    if not header or "t" not in header:
        raise ValueError(f"{path}: not a telemetry CSV (no 't' column)")
    index = {name: k for k, name in enumerate(header)}
    table = np.array([[float(v) if v != "" else np.nan for v in r] for r in rows], dtype=float).reshape(len(rows), -1)
    n = sum(1 for name in header if name.startswith("i_cmd_"))
    if n == 0:
        raise ValueError(f"{path}: no i_cmd_* columns")

    def cols(names: list[str]) -> NDArray[np.float64]:
        return np.column_stack([table[:, index[c]] if c in index else np.full(len(rows), np.nan) for c in names])

    return {
        "t": table[:, index["t"]],
        "ref": cols([f"ref_{a}" for a in _XYZ]),
        "meas": cols([f"meas_{a}" for a in _XYZ]),
        "est": cols([f"est_{a}" for a in _XYZ]),
        "i_cmd": cols([f"i_cmd_{k}" for k in range(n)]),
        "i_act": cols([f"i_meas_{k}" for k in range(n)]),
        "latency": cols(["latency_s"])[:, 0],
        "switch": cols(["switch"])[:, 0],
        "pos": cols([f"true_{a}" for a in _XYZ]),
        "weight": cols(["true_weight_N"])[:, 0],
    }
