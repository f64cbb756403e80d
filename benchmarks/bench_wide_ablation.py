"""What limits the strongest classical controller under the wide randomization: each group of
ranges held at its nominal value in turn.

For the force-scale observer with min-power allocation (``pid-sqp:observer=force-scale,
strategy=min-power``) on the 5-coil cube, this runs the ``wide`` level as shipped, then the same
level with one group of ranges held at the nominal plant's value (the calibration error and the
coils' cross-coupling; the camera noise, dropouts and outliers; latency and lag; the sample's radius
and weight; the force scale; the drag), and with the first two groups held together. It prints the
trials lost (with a Wilson 95% interval), the mean RMSE (mm) over the kept trials with a bootstrap
95% interval, the median, and each row's paired difference from the wide row (Wilcoxon signed-rank
p over the trials both keep). Seeds default to the validation
seeds (5000 on), so no test seed is spent. Results in docs/results.md.

``--tuning tuned`` runs the controller with the tuned loop (:mod:`baselines.tuning`) instead of the
paper's.

Run: ``python -m benchmarks.bench_wide_ablation [--trials 100] [--seed 5000] [--tuning paper|tuned]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from baselines import TUNING_NAMES, PidSqpPolicy
from benchmarks.common import machine
from eddy_gym.evaluation import evaluate
from eddy_gym.evaluation.benchmark_stats import bootstrap_mean_interval, wilcoxon_p, wilson_interval
from eddy_gym.plant.randomization import DomainRandomization

NO_CALIBRATION_ERROR = {
    "calibration_position": 0.0,
    "calibration_strength": 0.0,
    "calibration_direction": 0.0,
    "coupling": 0.0,
}
NOMINAL_CAMERAS = {"pixel_std": (0.5, 0.5), "dropout": (0.0, 0.0), "outlier": (0.0, 0.0)}
GROUPS = {
    "calibration error and coupling": NO_CALIBRATION_ERROR,
    "camera noise, dropouts, outliers (0.5 px)": NOMINAL_CAMERAS,
    "latency (1 frame) and lag (0.1 s)": {"latency_frames": (1, 1), "lag": (0.1, 0.1)},
    "radius (10 mm) and weight (56 uN)": {"radius": (0.01, 0.01), "weight": (56e-6, 56e-6)},
    "force scale (1)": {"force_scale": (1.0, 1.0)},
    "drag (1)": {"drag_scale": (1.0, 1.0)},
    "calibration error and coupling, and camera noise": {**NO_CALIBRATION_ERROR, **NOMINAL_CAMERAS},
}


def _row(
    label: str, ranges: DomainRandomization, trials: int, seed: int, base: dict[int, float] | None, tuning: str
) -> dict[int, float]:
    """Run one row and print it; returns each kept trial's RMSE (mm) by seed."""
    policy = PidSqpPolicy("5coil", "min-power", observer="force-scale", tuning=tuning)
    t0 = time.perf_counter()
    res = evaluate(
        policy, "5coil", "cube", trials, seed, progress=False, env_kwargs={"randomize": ranges}, batch_size=50
    )
    kept = {t.seed: float(t.rmse_mm) for t in res.trials if not t.lost and t.rmse_mm is not None}
    rmse = np.array(list(kept.values()))
    lost = trials - len(kept)
    lo, hi = bootstrap_mean_interval(rmse)
    lost_lo, lost_hi = wilson_interval(lost, trials)
    line = (
        f"{label:64s} RMSE {rmse.mean():.3f} mm [{lo:.3f}, {hi:.3f}] (median {np.median(rmse):.3f}), "
        f"lost {lost}/{trials} [{lost_lo:.2f}, {lost_hi:.2f}]"
    )
    if base is not None:
        both = sorted(set(kept) & set(base))
        diff = np.array([kept[k] - base[k] for k in both])
        line += f"; against wide: {diff.mean():+.3f} mm on {len(both)} kept by both, Wilcoxon p {wilcoxon_p(diff):.1g}"
    print(f"{line}, {time.perf_counter() - t0:.0f} s", flush=True)
    return kept


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=100, help="cube trials per row (default 100)")
    parser.add_argument("--seed", type=int, default=5000, help="first seed (default 5000, the validation seeds)")
    parser.add_argument(
        "--tuning", default="paper", choices=TUNING_NAMES, help="the controller's loop tuning (default paper)"
    )
    args = parser.parse_args(argv)
    print(f"machine: {machine()}; tuning {args.tuning}")
    wide = DomainRandomization.wide()
    base = _row("wide, as shipped", wide, args.trials, args.seed, None, args.tuning)
    for label, nominal in GROUPS.items():
        ranges = dataclasses.replace(wide, **nominal)
        _row(f"wide, nominal {label}", ranges, args.trials, args.seed, base, args.tuning)


if __name__ == "__main__":
    main()
