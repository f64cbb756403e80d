"""How the pid-sqp controller's loop tuning was chosen: a grid of the filter's noise model and the
PID's bandwidth, on validation seeds.

For the force-scale observer with min-power allocation (``pid-sqp:observer=force-scale,
strategy=min-power``) on the 5-coil cube, each grid point multiplies the paper's measurement
noise (0.15 mm per axis) by ``kr``, its process noise ((2 mm/s^2)^2 s) by ``kq``, and sets the
PID's bandwidth to ``bw`` (Hz). Each point runs ``--trials`` trials of ``--condition`` (``wide``
by default) from ``--seed`` (5000, the validation seeds: no test seed is spent) and prints the
trials lost, the mean RMSE (mm) over the kept trials with a bootstrap 95% interval and its paired
difference from the paper's tuning (Wilcoxon p over the trials both keep). How ``tuned`` (:mod:`baselines.tuning`) was chosen from this grid under ``wide``: of the
points that lost none of the 100 trials, three were within 0.01 mm of the lowest mean RMSE
(kr 3, kq 9, bw 0.6: 0.539 mm; kr 4, kq 16, bw 0.55: 0.541; kr 3, kq 9, bw 0.55: 0.542), a
difference well inside the noise, and the middle one in both noise and bandwidth was taken; it
was then checked, not chosen, on the nominal and rig plants (``--condition nominal``, ``rig``).
Results in docs/results.md ("A tuned loop").

Run: ``python -m benchmarks.bench_loop_tuning [--condition wide] [--trials 100] [--seed 5000]
[--grid KR,KQ,BW ...]`` (the default grid takes about 25 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines import TUNINGS, LoopTuning, PidSqpPolicy
from benchmarks.common import machine
from eddy_cli.benchmark import CONDITIONS, condition_env_kwargs
from eddy_gym.evaluation import evaluate
from eddy_gym.evaluation.benchmark_stats import bootstrap_mean_interval, wilcoxon_p

DEFAULT_GRID = (
    tuple((kr, kq, bw) for kr in (0.5, 1, 2, 4) for kq in (0.25, 1, 4) for bw in (0.3, 0.4, 0.55))
    + tuple((2, kq, bw) for kq in (4, 16, 64) for bw in (0.55, 0.7, 0.85) if (kq, bw) != (4, 0.55))
    + ((4, 4, 0.7), (4, 4, 0.85), (4, 16, 0.55), (4, 16, 0.7))
    + ((3, 9, 0.5), (3, 9, 0.55), (3, 9, 0.6))
)
"""(measurement-noise factor, process-noise factor, bandwidth Hz): the grid that was run, in three
rounds (a coarse one; then beyond its best corner, stopped once process noise 64 was clearly worse;
then between the two best points); 51 points."""


def grid_point(text: str) -> tuple[float, float, float]:
    """``KR,KQ,BW`` as three positive numbers, or an argparse error naming the text."""
    try:
        kr, kq, bw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a grid point is KR,KQ,BW (three numbers), got {text!r}") from None
    if not all(np.isfinite(v) and v > 0 for v in (kr, kq, bw)):
        raise argparse.ArgumentTypeError(f"KR, KQ and BW must be finite and > 0, got {text!r}")
    return kr, kq, bw


def run_point(kr: float, kq: float, bw: float, condition: str, trials: int, seed: int) -> dict[int, float | None]:
    """Each trial's RMSE (mm; None where lost) at one grid point."""
    paper = TUNINGS["paper"]
    tuning = LoopTuning(paper.measurement_std * kr, paper.accel_noise * kq, bw)
    policy = PidSqpPolicy("5coil", "min-power", observer="force-scale", tuning=tuning)
    res = evaluate(
        policy, "5coil", "cube", trials, seed, progress=False, env_kwargs=condition_env_kwargs(condition), batch_size=50
    )
    return {t.seed: (None if t.lost else float(t.rmse_mm)) for t in res.trials}  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--condition", default="wide", choices=sorted(CONDITIONS), help="benchmark condition")
    parser.add_argument("--trials", type=int, default=100, help="cube trials per grid point (default 100)")
    parser.add_argument("--seed", type=int, default=5000, help="first seed (default 5000, the validation seeds)")
    parser.add_argument("--grid", type=grid_point, nargs="+", default=list(DEFAULT_GRID), help="KR,KQ,BW points")
    args = parser.parse_args(argv)
    print(f"machine: {machine()}")
    print(f"{args.condition}, {args.trials} trials from seed {args.seed}; the paper's tuning is 1,1,0.4")
    base = run_point(1.0, 1.0, 0.4, args.condition, args.trials, args.seed)
    for kr, kq, bw in args.grid:
        t0 = time.perf_counter()
        point = base if (kr, kq, bw) == (1, 1, 0.4) else run_point(kr, kq, bw, args.condition, args.trials, args.seed)
        kept = np.array([v for v in point.values() if v is not None])
        lo, hi = bootstrap_mean_interval(kept)
        both = [s for s in point if point[s] is not None and base[s] is not None]
        diff = np.array([point[s] - base[s] for s in both])  # type: ignore[operator]
        paired = f"{diff.mean():+.3f} mm (p {wilcoxon_p(diff):.1g})" if diff.any() else "-"
        print(
            f"kr {kr:g}, kq {kq:g}, bw {bw:g} Hz: lost {args.trials - len(kept)}/{args.trials}, RMSE "
            f"{kept.mean():.3f} mm [{lo:.3f}, {hi:.3f}], against the paper's tuning {paired}, "
            f"{time.perf_counter() - t0:.0f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
