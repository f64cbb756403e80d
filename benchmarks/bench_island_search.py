"""The island search and the open-loop policy's online replanning, measured on the cube.

1. Along the cube, at points 3 mm apart, each point searched after the last:
   - the plain call ``stable_islands(system, position, force, alpha)`` (a cold search, compiled);
   - the same 64 starts with scipy's SLSQP (the search before it was compiled: the reference);
   - a warm search (:class:`baselines.IslandSearch`: the last islands continued, plus the first
     random starts).
   Their times, and what each finds against a 512-start search with another seed (a near-complete
   list): the share of those islands found, whether the stiffest is found first, and how often
   the plain call agrees with SLSQP and with the warm search (to one rounding unit, 1e-4 A).
   Target: the plain call <= 50 ms, returning the cold search's islands (it is one).
2. The open-loop policy on the nominal cube with its plan and replanning online (every 0.2 s):
   RMSE, lost, and the wall time of each online replan.

Run: ``python -m benchmarks.bench_island_search [--trials N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

import eddy_gym
from baselines import IslandSearch, OpenLoopPolicy, PidSqpPolicy, stable_islands
from baselines.islands import Island, StabilityModel, _island, _merged, _random_starts, maximise_margin
from baselines.scaling import SOLVER_UNITS_PER_NEWTON
from benchmarks.common import machine
from eddy_gym.evaluation import evaluate
from eddy_gym.tasks.trajectories import make_trajectory

WEIGHT_N = 56e-6
ROUNDING_A = 1e-4 + 1e-9


def _found(wanted: list[Island], got: list[Island]) -> list[bool]:
    return [any(np.abs(w.currents - g.currents).max() <= ROUNDING_A for g in got) for w in wanted]


def _same(a: list[Island], b: list[Island]) -> bool:
    return len(a) == len(b) and all(_found(a, b))


def slsqp_islands(system, position, alpha: float, n_starts: int = 64, seed: int = 0) -> list[Island]:
    """The cold search with scipy's SLSQP from the same starts (merged, rounded and sorted alike)."""
    model = StabilityModel(system, position, alpha)
    fd = np.array([0.0, 0.0, WEIGHT_N]) * SOLVER_UNITS_PER_NEWTON
    starts = _random_starts(system.n_coils, float(system.current_limit), n_starts, seed)
    with threadpool_limits(limits=1):
        ends = [maximise_margin(model, fd, np.array(x0), system.current_limit) for x0 in starts]
    return _merged((_island(model, fd, r.x[:-1]) if r.success else None for r in ends), 1.0)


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
    stable_islands(s, sel[0], force, alpha, n_starts=2)  # compile outside the timings
    search = IslandSearch(s, alpha)
    search(sel[0], force)
    times: dict[str, list[float]] = {"plain": [], "slsqp": [], "warm": []}
    recall: dict[str, list[bool]] = {"plain": [], "slsqp": [], "warm": []}
    top = dict.fromkeys(times, 0)
    agree_slsqp = agree_warm = n_warm = 0
    for p in sel[1:]:
        got = {}
        for kind, run in (
            ("warm", lambda p=p: search(p, force)),
            ("plain", lambda p=p: stable_islands(s, p, force, alpha)),
            ("slsqp", lambda p=p: slsqp_islands(s, p, alpha)),
        ):
            t0 = time.perf_counter()
            got[kind] = run()
            times[kind].append(time.perf_counter() - t0)
        n_warm += search.last_was_warm
        full = stable_islands(s, p, force, alpha, n_starts=512, seed=7)
        for kind, found in got.items():
            recall[kind] += _found(full, found)
            top[kind] += bool(full) and bool(found) and _found(full[:1], found[:1])[0]
        agree_slsqp += _same(got["plain"], got["slsqp"])
        agree_warm += _same(got["plain"], got["warm"])
    n = len(sel) - 1
    ms = {k: np.array(v) * 1e3 for k, v in times.items()}
    print(
        f"{name}, {n} cube points {spacing * 1e3:.0f} mm apart: the plain call (cold, compiled) median "
        f"{np.median(ms['plain']):.1f} ms, max {ms['plain'].max():.1f} ms (target <= 50 ms); SLSQP, the same starts, "
        f"median {np.median(ms['slsqp']):.0f} ms: {np.median(ms['slsqp']) / np.median(ms['plain']):.1f}x; "
        f"warm ({n_warm} warm) median {np.median(ms['warm']):.1f} ms"
    )
    print(
        f"  of the 512-start search's {len(recall['plain'])} islands: plain finds {np.mean(recall['plain']):.1%}, "
        f"SLSQP {np.mean(recall['slsqp']):.1%}, warm {np.mean(recall['warm']):.1%}; stiffest first: plain "
        f"{top['plain']}/{n}, SLSQP {top['slsqp']}/{n}, warm {top['warm']}/{n}; the plain call returns SLSQP's "
        f"islands at {agree_slsqp}/{n} points, the warm search's at {agree_warm}/{n}"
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
