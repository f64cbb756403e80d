"""The files of a training run's folder: JSON metadata, CSV tables, the model with its statistics."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_json", "write_rows", "write_episodes", "save_model"]


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """``doc`` as indented JSON (numpy scalars and arrays as numbers and lists, anything else as its string)."""
    path.write_text(json.dumps(doc, indent=1, default=_json_default))


def write_rows(path: Path, rows: list[dict[str, Any]], fields: list[str] | None = None) -> None:
    """``rows`` as CSV with a header (default: the first row's keys)."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields or list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def write_episodes(run: Path, history: list[tuple[int, float]]) -> None:
    """``episodes.csv``: each training episode's return, by the env step it ended at."""
    write_rows(run / "episodes.csv", [{"steps": s, "return": r} for s, r in history], ["steps", "return"])


def save_model(model: Any, env: Any, path: Path, statistics: Path | None) -> None:
    """The SB3 model at ``path`` and, where the env normalises (``statistics`` given), its statistics there."""
    model.save(path)
    if statistics is not None:
        env.save(str(statistics))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
