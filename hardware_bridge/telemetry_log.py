"""The rollout's telemetry: a CSV row per control update, flushed as it is written, and a JSON sidecar.

The columns start with those of :func:`eddy_gym.evaluation.telemetry.telemetry_columns` without the
simulator's ``true_*`` truth (``t, ref_*, meas_*, est_*, i_cmd_*, i_meas_*, latency_s,
switch``; SI units), so :func:`eddy_gym.evaluation.telemetry.read_telemetry` and every tool that reads
``eddy-gym evaluate``'s trial CSVs read it too.  The bridge adds, after those:

* ``policy_t``: s since the hand-over to the policy (empty while the start current holds the
  sample; ``t`` itself counts from the start of the loop, right after arming);
* ``phase``: 0 while the start current holds the sample, 1 once the policy runs;
* ``loop_s``: the update's compute time from the start of the tick to the command sent (s);
  ``late_s``: how late the tick started against its schedule (s);
* per camera ``k``: ``cam{k}_u, cam{k}_v`` (the raw detected pixel, before undistortion, px;
  empty if none), ``cam{k}_t`` (its arrival time on the run's clock, s) and ``cam{k}_frame``
  (the camera's frame counter): each camera's frame of the group this update triangulated (frames
  grouped by arrival time), else its newest frame;
* ``meas_t``: the time the update's fix stands for, the mean arrival time of its frames (s, the
  run's clock; empty without a fix); ``fix_views``: how many cameras it used (0: no fix);
  ``fix_rejected``: why new frames gave no fix: 0 not rejected, 1 no consistent views, 2 a two-view
  fix away from the last fix of three views, 3 a fix inconsistent with the estimate's prediction.

:class:`DetectionWriter` logs **every** frame's detection (``<log>-detections.csv``), also the
frames that arrived between two updates, so a run can be re-triangulated and its latency
fitted offline.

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

from eddy_gym.atomic_file import write_text_atomic
from eddy_gym.evaluation.telemetry import telemetry_columns

__all__ = ["TelemetryWriter", "DetectionWriter", "bridge_columns", "DETECTION_COLUMNS"]


def bridge_columns(n_coils: int, n_cameras: int) -> list[str]:
    """The rollout CSV's header."""
    cols = [c for c in telemetry_columns(n_coils) if not c.startswith("true_")]
    cols += ["policy_t", "phase", "loop_s", "late_s"]
    for k in range(n_cameras):
        cols += [f"cam{k}_u", f"cam{k}_v", f"cam{k}_t", f"cam{k}_frame"]
    return cols + ["meas_t", "fix_views", "fix_rejected"]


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
        """Write ``doc`` as strict JSON (NaN and infinities become null) beside the log, atomically."""
        return write_text_atomic(self.sidecar, json.dumps(_json_safe(doc), indent=2, default=str, allow_nan=False))

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


def _json_safe(value: Any) -> Any:
    """``value`` with non-finite floats replaced by None, recursively (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


DETECTION_COLUMNS = ["camera", "frame", "t", "u_raw", "v_raw", "u", "v", "area_px", "found", "process_s"]
"""Columns of the detection log: camera index, its frame counter, arrival (s on the run's clock),
raw and undistorted pixel (px), blob area (px^2), found (0/1), detection time (s)."""


class DetectionWriter:
    """Every processed frame of every camera, one row each, flushed per call of :meth:`write`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fh = self.path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(DETECTION_COLUMNS)
        self._fh.flush()
        self.rows = 0

    def write(self, camera: int, results: Sequence[Any], t0: float) -> None:
        """Rows for camera ``camera``'s ``results`` (:class:`~hardware_bridge.cameras.FrameResult`), times from ``t0``."""
        for r in results:
            d = r.detection
            self._csv.writerow(
                [camera, r.index, _cell(r.t - t0), _cell(r.raw_u), _cell(r.raw_v), _cell(d.u), _cell(d.v),
                 _cell(d.area), int(d.found), _cell(r.process_s)]
            )  # fmt: skip
            self.rows += 1
        if results:
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()
