"""A 4-seed sweep on local Ray Tune against 4 sequential ``eddy-gym train`` runs, and Ray's overhead.

Each run trains PPO at the residual level (the shipped config) for ``--timesteps`` env steps and
evaluates on ``--eval-trials`` cube trials at the end, as every sweep trial does. Three timings:

1. sequential: 4 ``eddy-gym train`` processes one after another (each starts Python, imports
   torch, builds its env);
2. sweep, 2 trials at a time (this machine's CPUs), and 3. sweep, one trial at a time.

Ray's overhead per trial = (one-at-a-time sweep wall - sequential wall) / 4: what running the same
trials through Tune costs beyond running them one after another by hand (Ray's start and shutdown,
the worker, checkpoint copies, bookkeeping). ``ray.init`` alone is timed too. Run: ``python -m benchmarks.bench_sweep [--timesteps N]`` (``distributed`` extra).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import machine

SEEDS = 4


def _train_cmd(seed: int, out: Path, timesteps: int, eval_trials: int) -> list[str]:
    return [sys.executable, "-m", "eddy_cli", "train", "--algo", "ppo", "--action", "residual", "--seed", str(seed),
            "--timesteps", str(timesteps), "--eval-every", "0", "--eval-trials", str(eval_trials),
            "--checkpoint-every", "0", "--no-progress", "--out", str(out)]  # fmt: skip


def _sweep_cmd(out: Path, timesteps: int, eval_trials: int, concurrent: int) -> list[str]:
    return [sys.executable, "-m", "eddy_cli", "sweep", "--action", "residual", "--seeds", str(SEEDS),
            "--timesteps", str(timesteps), "--eval-trials", str(eval_trials), "--max-concurrent", str(concurrent),
            "--quiet", "--out", str(out)]  # fmt: skip


def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return time.perf_counter() - t0


def _ray_init_s() -> float:
    code = (
        "import time, ray; t0 = time.perf_counter(); ray.init(include_dashboard=False, log_to_driver=False); "
        "t1 = time.perf_counter(); ray.shutdown(); print(t1 - t0, time.perf_counter() - t1)"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
    return float(out[0]) + float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=100_000, help="env steps per run")
    ap.add_argument("--eval-trials", type=int, default=2, help="cube trials of each run's final evaluation")
    args = ap.parse_args()
    print(machine())
    print(f"PPO residual, {args.timesteps} steps + {args.eval_trials} cube trials per run, {SEEDS} seeds")
    work = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    try:
        per_run = []
        for seed in range(SEEDS):
            per_run.append(_timed(_train_cmd(seed, work / f"train-{seed}", args.timesteps, args.eval_trials)))
        sequential = sum(per_run)
        inner = [
            json.loads((work / f"train-{s}" / "model.json").read_text())["training"]["wall_s"] for s in range(SEEDS)
        ]
        sweep2 = _timed(_sweep_cmd(work / "sweep-2", args.timesteps, args.eval_trials, 2))
        sweep1 = _timed(_sweep_cmd(work / "sweep-1", args.timesteps, args.eval_trials, 1))
        for name in ("sweep-1", "sweep-2"):
            with (work / name / "results.csv").open() as fh:
                rows = list(csv.DictReader(fh))
            if len(rows) != SEEDS or any(r["status"] != "TERMINATED" for r in rows):
                raise SystemExit(f"{name}: not every trial finished: {[(r['trial'], r['status']) for r in rows]}")
            if name == "sweep-1":
                trial_walls = [float(r["wall_s"]) for r in rows]
        ray_init = _ray_init_s()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"sequential eddy-gym train x{SEEDS}: {sequential:7.1f} s  (per run {min(per_run):.1f}-{max(per_run):.1f} s; "
          f"learn() alone {min(inner):.1f}-{max(inner):.1f} s)")  # fmt: skip
    print(f"sweep, 2 trials at a time:       {sweep2:7.1f} s  speed-up x{sequential / sweep2:.2f}")
    print(f"sweep, 1 trial at a time:        {sweep1:7.1f} s  (trials' own wall {sum(trial_walls):.1f} s)")
    print(f"Ray overhead per trial:          {(sweep1 - sequential) / SEEDS:7.1f} s  against sequential processes; "
          f"{(sweep1 - sum(trial_walls)) / SEEDS:.1f} s beyond the trials' own wall "
          f"(ray.init + shutdown alone {ray_init:.1f} s, once per sweep)")  # fmt: skip


if __name__ == "__main__":
    main()
