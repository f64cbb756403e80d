"""``curve.png``: a training run's episode returns and validation evaluations against env steps."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_curve"]


def plot_curve(
    run: Path, rows: list[dict[str, Any]], history: list[tuple[int, float]], trajectory: str = "cube"
) -> None:
    """``run/curve.png``: training episode return (``history``: env steps, return) and the evaluations
    on ``trajectory`` (``rows`` of ``evaluations.csv``: RMSE in mm and lost trials) against env steps."""
    from eddy_gym.evaluation.figures import new_figure

    monitor = history
    steps: Sequence[Any]
    fig = new_figure(figsize=(7.0, 5.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    if monitor:
        steps, returns = zip(*monitor)
        ax1.plot(steps, returns, ".", ms=2, alpha=0.4, label="episode")
        k = max(len(returns) // 20, 1)
        smooth = np.convolve(returns, np.ones(k) / k, mode="valid")
        ax1.plot(steps[k - 1 :], smooth, "-", label=f"mean of {k}")
        ax1.legend(loc="lower right")
    ax1.set_ylabel("training return")
    steps = [r["steps"] for r in rows]
    ax2.plot(steps, [np.nan if r["rmse_mm"] is None else r["rmse_mm"] for r in rows], "o-", label="RMSE (mm)")
    extra = [k for k in rows[0] if k.startswith("rmse_mm_")] if rows else []
    for key in extra:  # the --eval-also conditions
        values = [np.nan if r[key] is None else r[key] for r in rows]
        ax2.plot(steps, values, "s--", label=f"RMSE, {key[len('rmse_mm_') :]} (mm)")
    if extra:
        ax2.legend(loc="upper right")
    ax2.set_ylabel(f"{trajectory} RMSE (mm)")
    ax3 = ax2.twinx()
    ax3.step(steps, [r["lost"] for r in rows], "r--", where="post", label="lost")
    ax3.set_ylabel("lost trials", color="r")
    ax2.set_xlabel("env steps")
    fig.suptitle(run.name)
    fig.tight_layout()
    fig.savefig(run / "curve.png", dpi=110)
