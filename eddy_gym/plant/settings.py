"""Fixed plant parameters: ``plant_set=`` (``--plant-set KEY=VALUE``, ``--plant-file params.json``).

A fixed parameter takes its value exactly in every trial: its trial variation
and its randomization are off (a fixed ``weight_N`` has no spread, drift or
ramp).  The others vary as the plant and ``randomize`` say.  The keys, in SI:

| key | meaning | unit |
| --- | --- | --- |
| ``force_scale`` | multiplier of the magnetic force (0.5: the paper's formula read with peak amplitudes) | 1 |
| ``weight_N`` | true effective weight (buoyancy-corrected) | N |
| ``drag_scale`` | multiplier of the drag law | 1 |
| ``lag_s`` | coil current time constant | s |
| ``latency_s`` | camera latency, a whole number of control periods | s |
| ``slew_A_per_s`` | coil slew-rate limit | A/s |
| ``pixel_std_px`` | white pixel noise | px |

A plant file is JSON: ``{"force_scale": 1.2, ...}`` or, as ``eddy-gym identify``
writes it, ``{"force_scale": {"value": 1.2, "std": 0.03}, ...}`` (only
``value`` is used; other top-level keys that are not parameters, such as
``"fit"``, are ignored).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["PLANT_PARAMETERS", "check_plant_set", "parse_plant_set", "load_plant_file", "latency_frames_of"]

PLANT_PARAMETERS: dict[str, tuple[str, float, float]] = {
    "force_scale": ("force multiplier", 1e-3, 1e3),
    "weight_N": ("true effective weight (N)", -1.0, 1.0),
    "drag_scale": ("drag multiplier", 1e-3, 1e3),
    "lag_s": ("coil time constant (s)", 1e-4, 10.0),
    "latency_s": ("camera latency (s)", 0.0, 1.0),
    "slew_A_per_s": ("coil slew limit (A/s)", 1e-3, math.inf),
    "pixel_std_px": ("pixel noise (px)", 0.0, 1e3),
}
"""Each settable parameter: (what it is, lowest, highest allowed value)."""


def check_plant_set(values: Mapping[str, Any] | None) -> dict[str, float]:
    """Validated fixed parameters (floats) from a mapping; None is no fixed parameter.

    :raises ValueError: an unknown key, a value that is not a finite number, or one out of range
    """
    if values is None:
        return {}
    if not isinstance(values, Mapping):
        raise ValueError(f"plant_set must be a mapping of {sorted(PLANT_PARAMETERS)} to numbers, got {values!r}")
    out: dict[str, float] = {}
    for key, value in values.items():
        if key not in PLANT_PARAMETERS:
            raise ValueError(f"unknown plant parameter {key!r}; allowed: {sorted(PLANT_PARAMETERS)}")
        what, lo, hi = PLANT_PARAMETERS[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"plant parameter {key} ({what}) must be a finite number, got {value!r}")
        if not lo <= value <= hi:
            raise ValueError(f"plant parameter {key} ({what}) must be in [{lo:g}, {hi:g}], got {value!r}")
        out[key] = float(value)
    return out


def parse_plant_set(items: Iterable[str]) -> dict[str, float]:
    """``["force_scale=0.5", "lag_s=0.15"]`` as validated parameters (a key given twice: the last wins).

    :raises ValueError: not ``KEY=VALUE``, an unknown key, a value that is not a finite number
    """
    values: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--plant-set expects KEY=VALUE, got {item!r}; keys: {sorted(PLANT_PARAMETERS)}")
        try:
            values[key.strip()] = float(text)
        except ValueError:
            raise ValueError(f"--plant-set {key.strip()}: expected a number, got {text!r}") from None
    return check_plant_set(values)


def load_plant_file(path: str | Path) -> dict[str, float]:
    """Fixed parameters from a plant file (see the module docstring).

    :raises ValueError: not JSON, not an object, a parameter without a numeric ``value``, a bad value
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a JSON plant file: {exc}") from None
    except ValueError as exc:  # NaN or Infinity
        raise ValueError(f"{path}: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a plant file is a JSON object of parameters, got {type(doc).__name__}")
    values: dict[str, Any] = {}
    for key, entry in doc.items():
        if key not in PLANT_PARAMETERS:
            continue
        if isinstance(entry, dict):
            if "value" not in entry:
                raise ValueError(f'{path}: {key}: expected a number or {{"value": number, ...}}, got {entry!r}')
            entry = entry["value"]
        values[key] = entry
    if not values:
        raise ValueError(f"{path}: no plant parameter in the file; expected some of {sorted(PLANT_PARAMETERS)}")
    try:
        return check_plant_set(values)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number a plant file may hold")


def latency_frames_of(latency_s: float, control_hz: float) -> int:
    """Camera latency in control periods; it must be a whole number of them (within 1%).

    :raises ValueError: a latency between two frame counts
    """
    frames = latency_s * control_hz
    whole = int(round(frames))
    if abs(frames - whole) > 0.01:
        raise ValueError(
            f"plant parameter latency_s must be a whole number of control periods ({1 / control_hz:.6g} s), "
            f"got {latency_s!r} ({frames:.3f} periods)"
        )
    return whole
