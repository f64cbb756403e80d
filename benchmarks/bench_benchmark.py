"""Wall time of an ``eddy-gym benchmark``: 2 policies x 3 conditions x N trials (default 100).

The paper's controller and the force-scale observer on the nominal plant, the default and the wide
randomization, seeds 1000..1000+N-1, into a temporary folder; prints the whole run's wall time, the
trials per second and each cell's time (from its trials' telemetry files). Results in
docs/benchmarks.md.

Run: ``python -m benchmarks.bench_benchmark [--trials N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine
from eddy_cli.benchmark import BenchmarkSettings, run_benchmark


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    args = parser.parse_args(argv)
    print(machine())
    settings = BenchmarkSettings.parse(
        ["pid-sqp", "pid-sqp:observer=force-scale"], ["nominal", "default", "wide"], trials=args.trials, seed=1000
    )
    # compile outside the timing: one short trial of each policy
    with tempfile.TemporaryDirectory() as warm:
        run_benchmark(
            BenchmarkSettings.parse(["pid-sqp", "pid-sqp:observer=force-scale"], trials=1), warm, progress=False
        )
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        outcome = run_benchmark(settings, out, progress=False)
        wall = time.perf_counter() - t0
        cells = sorted(Path(out, "runs").glob("*/*"))
        starts = {c: min(p.stat().st_mtime for p in c.glob("trial_*.csv")) for c in cells}
        ends = {c: max(p.stat().st_mtime for p in c.glob("trial_*.csv")) for c in cells}
    trials = outcome.finished
    print(
        f"benchmark, 2 policies x 3 conditions x {args.trials} trials: {wall:.0f} s wall, {trials / wall:.2f} trials/s"
    )
    for c in cells:
        print(f"  {c.parent.name}/{c.name}: first to last trial {ends[c] - starts[c]:.0f} s")
    for r in outcome.rows:
        print(f"  {r['policy']} {r['condition']}: lost {r['lost']}/{r['trials']}, RMSE {r['rmse_mm_mean']:.3f} mm")


if __name__ == "__main__":
    main()
