"""The warm island search and the open-loop policy's online replanning, measured on the cube.

1. Along the cube, at points 3 mm apart: the time of a warm search (the last islands continued,
   plus the first random starts of the cold search) against a cold one (64 seeded starts), and
   what each finds against a 512-start search with another seed (a near-complete list): the share
   of those islands found, whether the stiffest is found first, and how often warm and cold agree
   (to one rounding unit, 1e-4 A).  Target: a warm search <= 50 ms.
2. The open-loop policy on the nominal cube with its plan and replanning online (every 0.2 s):
   RMSE, lost, and the wall time of each online replan.

Run: ``python -m benchmarks.bench_island_search [--trials N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import eddy_gym
from baselines import IslandSearch, OpenLoopPolicy, PidSqpPolicy, stable_islands
from baselines.islands import Island
from benchmarks.common import machine
from eddy_gym.evaluation import evaluate
from eddy_gym.tasks.trajectories import make_trajectory

WEIGHT_N = 56e-6
ROUNDING_A = 1e-4 + 1e-9


def _found(wanted: list[Island], got: list[Island]) -> list[bool]:
    return [any(np.abs(w.currents - g.currents).max() <= ROUNDING_A for g in got) for w in wanted]


def along_the_cube(name: str, spacing: float = 3e-3, points: int = 30) -> None:
    s = eddy_gym.load_system(name)
    alpha = PidSqpPolicy(name).model.alpha
    force = [0.0, 0.0, WEIGHT_N]
    traj = make_trajectory("cube", s.workspace)
    path = traj.position(np.arange(0.0, traj.duration, 0.1))
    sel = [path[0]]
    for p in path[1:]:
        if np.linalg.norm(p - sel[-1]) >= spacing and len(sel) < points:
            sel.append(p)
    stable_islands(s, sel[0], force, alpha, n_starts=2, warm=False)  # compile outside the timings
    search = IslandSearch(s, alpha)
    search(sel[0], force)
    warm_t, cold_t, rec_w, rec_c, top_w, top_c, agree, n_warm = [], [], [], [], 0, 0, 0, 0
    for p in sel[1:]:
        t0 = time.perf_counter()
        warm = search(p, force)
        warm_t.append(time.perf_counter() - t0)
        n_warm += search.last_was_warm
        t0 = time.perf_counter()
        cold = stable_islands(s, p, force, alpha, warm=False)
        cold_t.append(time.perf_counter() - t0)
        full = stable_islands(s, p, force, alpha, n_starts=512, seed=7, warm=False)
        rec_w += _found(full, warm)
        rec_c += _found(full, cold)
        top_w += bool(full) and bool(warm) and _found(full[:1], warm[:1])[0]
        top_c += bool(full) and bool(cold) and _found(full[:1], cold[:1])[0]
        agree += len(warm) == len(cold) and all(_found(warm, cold))
    n = len(sel) - 1
    w, c = np.array(warm_t) * 1e3, np.array(cold_t) * 1e3
    print(
        f"{name}, {n} cube points {spacing * 1e3:.0f} mm apart ({n_warm} warm): warm median {np.median(w):.1f} ms, "
        f"max {w.max():.1f} ms (target <= 50 ms); cold median {np.median(c):.0f} ms: {np.median(c) / np.median(w):.1f}x"
    )
    print(
        f"  of the 512-start search's {len(rec_w)} islands: warm finds {np.mean(rec_w):.1%}, cold {np.mean(rec_c):.1%}; "
        f"stiffest first: warm {top_w}/{n}, cold {top_c}/{n}; warm and cold agree at {agree}/{n} points"
    )


def replanning_on_the_cube(trials: int, seed: int) -> None:
    for mode in ("plan", "online"):
        policy = OpenLoopPolicy("5coil", "cube", replan=mode)
        t0 = time.perf_counter()
        res = evaluate(policy, "5coil", "cube", trials, seed, progress=False, batch_size=1)
        wall = time.perf_counter() - t0
        rmse = np.array([t.rmse_mm for t in res.trials if not t.lost])
        lost = sum(t.lost for t in res.trials)
        line = (
            f"open loop, {mode:6s}, nominal cube, seeds {seed}-{seed + trials - 1}: RMSE {rmse.mean():.3f} +- "
            f"{rmse.std(ddof=1) if len(rmse) > 1 else 0.0:.3f} mm, {lost}/{trials} lost, {wall:.0f} s"
        )
        if mode == "online":
            r = np.array(policy.controller.replan_seconds[1:]) * 1e3  # the last trial's, after its cold start
            line += f"; a replan: median {np.median(r):.1f} ms, p95 {np.percentile(r, 95):.1f} ms, max {r.max():.1f} ms"
        print(line, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10, help="cube trials per mode (default 10)")
    parser.add_argument("--seed", type=int, default=1000, help="first trial seed (default 1000)")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    for name in ("5coil", "4coil"):
        along_the_cube(name)
    replanning_on_the_cube(args.trials, args.seed)


if __name__ == "__main__":
    main()
