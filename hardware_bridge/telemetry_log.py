"""The rollout's telemetry: a CSV row per control update, flushed as it is written, and a JSON sidecar.

The columns start with those of :func:`eddy_gym.telemetry.telemetry_columns` without the
simulator's ``true_*`` truth (``t, ref_*, meas_*, est_*, i_cmd_*, i_meas_*, latency_s,
switch``; SI units), so :func:`eddy_gym.telemetry.read_telemetry` and every tool that reads
``eddy-gym evaluate``'s trial CSVs read it too.  The bridge adds, after those:

* ``phase``: 0 while the start current holds the sample, 1 once the policy runs
  (``t`` counts from the hand-over, so hold rows have ``t < 0``);
* ``loop_s``: the update's compute time from the start of the tick to the command sent (s);
  ``late_s``: how late the tick started against its schedule (s);
* per camera ``k``: ``cam{k}_u, cam{k}_v`` (the raw detected pixel, before undistortion, px;
  empty if none), ``cam{k}_t`` (its arrival time on the run's clock, s) and ``cam{k}_frame``
  (the camera's frame counter), so a run can be re-triangulated and its latency fitted offline.

Each row is flushed to the operating system as it is written: killing the process loses
nothing already written; a power cut loses what the OS had not yet stored.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from eddy_gym.telemetry import telemetry_columns

__all__ = ["TelemetryWriter", "bridge_columns"]


def bridge_columns(n_coils: int, n_cameras: int) -> list[str]:
    """The rollout CSV's header."""
    cols = [c for c in telemetry_columns(n_coils) if not c.startswith("true_")]
    cols += ["phase", "loop_s", "late_s"]
    for k in range(n_cameras):
        cols += [f"cam{k}_u", f"cam{k}_v", f"cam{k}_t", f"cam{k}_frame"]
    return cols


def _cell(v: Any) -> str:
    if v is None:
        return ""
    f = float(v)
    return "" if math.isnan(f) else repr(round(f, 9))


class TelemetryWriter:
    """Writes rows as they come; :meth:`write_sidecar` (re)writes ``<log>.json`` atomically."""

    def __init__(self, path: str | Path, n_coils: int, n_cameras: int) -> None:
        self.path = Path(path)
        self.columns = bridge_columns(n_coils, n_cameras)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.columns)
        self._fh.flush()
        self.rows = 0

    @property
    def sidecar(self) -> Path:
        return self.path.with_suffix(".json")

    def write(self, values: Sequence[Any]) -> None:
        """One row, in :attr:`columns` order (None or NaN: empty), flushed."""
        if len(values) != len(self.columns):
            raise ValueError(f"telemetry row has {len(values)} values, the header {len(self.columns)}")
        self._csv.writerow([_cell(v) for v in values])
        self._fh.flush()
        self.rows += 1

    def write_sidecar(self, doc: dict[str, Any]) -> Path:
        tmp = self.sidecar.with_name(self.sidecar.name + ".part")
        tmp.write_text(json.dumps(doc, indent=2, default=str), encoding="utf-8")
        tmp.replace(self.sidecar)
        return self.sidecar

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()
