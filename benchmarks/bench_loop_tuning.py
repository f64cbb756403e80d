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
(kr 3, kq 9, bw 0.6: 0.538 mm; kr 3, kq 9, bw 0.55: 0.540; kr 4, kq 16, bw 0.55: 0.541), a
difference well inside the noise. The one taken, kr 3, kq 9, bw 0.55, has the lower bandwidth of
the two at kr 3 (more phase margin) and the lower noise of the two at 0.55 Hz; by fewest lost and
then lowest mean alone, the 0.6 Hz point would have been taken. It was then checked, not chosen,
on the nominal and rig plants (``--condition nominal``, ``rig``). ``--schedule`` estimates what
retuning per trial by its camera noise could add (docs/results.md).
Results in docs/results.md ("A tuned loop").

Run: ``python -m benchmarks.bench_loop_tuning [--condition wide] [--trials 100] [--seed 5000]
[--grid KR,KQ,BW ...] [--gate-chi2 X | --no-gate] [--schedule] [--json FILE]`` (the default grid
takes about 28 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import eddy_gym  # noqa: F401  (registers the envs)
from baselines import TUNINGS, LoopTuning, PidSqpPolicy
from baselines.ekf import GATE_CHI2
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


def trials_type(text: str) -> int:
    """``--trials``: an integer >= 1, or an argparse error naming the text."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"--trials must be an integer >= 1, got {text!r}")
    return value


def grid_point(text: str) -> tuple[float, float, float]:
    """``KR,KQ,BW`` as three positive numbers, or an argparse error naming the text."""
    try:
        kr, kq, bw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a grid point is KR,KQ,BW (three numbers), got {text!r}") from None
    if not all(np.isfinite(v) and v > 0 for v in (kr, kq, bw)):
        raise argparse.ArgumentTypeError(f"KR, KQ and BW must be finite and > 0, got {text!r}")
    return kr, kq, bw


TUNED_POINT = (3.0, 9.0, 0.55)
"""The grid point that is ``tuning=tuned`` (the same numbers, bit for bit)."""
NOISE_BINS = (0.0, 0.7, 1.2, 1.6, 2.1)
"""Edges (px) of the bins of the trials' true camera noise that the schedule estimate uses."""


def run_point(
    kr: float, kq: float, bw: float, condition: str, trials: int, seed: int, gate: float | None
) -> dict[int, float | None]:
    """Each trial's RMSE (mm; None where lost) at one grid point (``gate``: the EKF's chi-square gate, None: off)."""
    paper = TUNINGS["paper"]
    tuning = LoopTuning(paper.measurement_std * kr, paper.accel_noise * kq, bw)
    policy = PidSqpPolicy(
        "5coil", "min-power", observer="force-scale", tuning=tuning, gate=gate is not None, gate_chi2=gate or GATE_CHI2
    )
    res = evaluate(
        policy, "5coil", "cube", trials, seed, progress=False, env_kwargs=condition_env_kwargs(condition), batch_size=50
    )
    return {t.seed: (None if t.lost else float(t.rmse_mm)) for t in res.trials}  # type: ignore[arg-type]


def pixel_noise(condition: str, trials: int, seed: int) -> dict[int, float]:
    """Each trial's true camera noise (px), from the env's privileged ``info["plant"]``."""
    env = gym.make("EddySphere-5coil-v0", trajectory="cube", **condition_env_kwargs(condition))
    return {s: float(env.reset(seed=s)[1]["plant"]["pixel_std_px"]) for s in range(seed, seed + trials)}


def schedule_estimate(
    points: dict[tuple[float, float, float], dict[int, float | None]], noise: dict[int, float]
) -> None:
    """Print, per bin of true camera noise, the best point's mean RMSE in that bin (picked on the same
    trials: optimistic) beside the shipped ``tuned`` point's (the first point's if the grid lacks it),
    and the per-trial minimum over all points."""
    first = points.get(TUNED_POINT, next(iter(points.values())))
    for lo, hi in zip(NOISE_BINS, NOISE_BINS[1:]):
        seeds = [s for s in noise if lo <= noise[s] < hi and first[s] is not None]
        if not seeds:
            continue
        means = {
            k: float(np.mean([p[s] for s in seeds])) for k, p in points.items() if all(p[s] is not None for s in seeds)
        }
        best = min(means, key=means.__getitem__)
        floor = np.mean([min(p[s] for p in points.values() if p[s] is not None) for s in seeds])
        print(
            f"camera noise {lo:g}-{hi:g} px, {len(seeds)} trials: tuned (or the first point) {np.mean([first[s] for s in seeds]):.3f} mm, "
            f"best point in the bin {best} {means[best]:.3f} mm, per-trial minimum over all points {floor:.3f} mm"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--condition", default="wide", choices=sorted(CONDITIONS), help="benchmark condition")
    parser.add_argument("--trials", type=trials_type, default=100, help="cube trials per grid point (default 100)")
    parser.add_argument("--seed", type=int, default=5000, help="first seed (default 5000, the validation seeds)")
    parser.add_argument("--grid", type=grid_point, nargs="+", default=list(DEFAULT_GRID), help="KR,KQ,BW points")
    gate = parser.add_mutually_exclusive_group()
    gate.add_argument(
        "--gate-chi2", type=float, default=GATE_CHI2, help=f"the EKF's outlier gate (default {GATE_CHI2})"
    )
    gate.add_argument("--no-gate", action="store_true", help="no outlier gate")
    parser.add_argument(
        "--schedule", action="store_true", help="also estimate what retuning per camera-noise level could gain"
    )
    parser.add_argument("--json", type=Path, help="write every point's per-trial RMSE (mm; null: lost) here")
    args = parser.parse_args(argv)
    gate_chi2 = None if args.no_gate else args.gate_chi2
    print(f"machine: {machine()}")
    print(
        f"{args.condition}, {args.trials} trials from seed {args.seed}, gate {gate_chi2}; the paper's tuning is 1,1,0.4 "
        f"(the reference runs with the paper's gate)"
    )
    base = run_point(1.0, 1.0, 0.4, args.condition, args.trials, args.seed, GATE_CHI2)
    points: dict[tuple[float, float, float], dict[int, float | None]] = {}
    for kr, kq, bw in args.grid:
        t0 = time.perf_counter()
        same = (kr, kq, bw) == (1, 1, 0.4) and gate_chi2 == GATE_CHI2
        point = base if same else run_point(kr, kq, bw, args.condition, args.trials, args.seed, gate_chi2)
        points[(kr, kq, bw)] = point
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
    if args.json:
        args.json.write_text(
            json.dumps([{"kr": k[0], "kq": k[1], "bw": k[2], "rmse_mm": p} for k, p in points.items()])
        )
    if args.schedule:
        schedule_estimate(points, pixel_noise(args.condition, args.trials, args.seed))


if __name__ == "__main__":
    main()
