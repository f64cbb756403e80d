"""Compiled control step (EKF + PID + allocation, one observation in, one action out): the median per
strategy over one nominal cube trial, printed as JSON.

It imports the packages of the current folder first, so the same file times another checkout for an
A/B comparison::

    git worktree add /tmp/before <commit>
    (cd /tmp/before && python /path/to/eddy-gym/benchmarks/bench_control_step.py)
    python -m benchmarks.bench_control_step

Alternate the two a few times: this VM's timings drift by up to 2x. Results in docs/benchmarks.md.
"""

from __future__ import annotations

import json
import os
import sys
import time

sys.path.insert(0, os.getcwd())

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import eddy_gym  # noqa: E402,F401  (registers the envs)
from baselines import PidSqpPolicy  # noqa: E402

CASES = (("min-delta", "paper"), ("min-power", "paper"), ("reference", "paper"), ("min-delta", "force-scale"))


def main() -> None:
    out = {}
    for strategy, observer in CASES:
        policy = PidSqpPolicy("5coil", strategy, observer=observer)
        env = gym.make("EddySphere-5coil-v0")
        obs, _ = env.reset(seed=0)
        times = []
        for k in range(3270):
            t0 = time.perf_counter()
            action, _ = policy.predict(obs, episode_start=k == 0)
            times.append(time.perf_counter() - t0)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        out[f"{strategy}/{observer}"] = round(float(np.median(np.array(times[30:])) * 1e3), 4)  # ms
    print(json.dumps({"control_step_median_ms": out}))


if __name__ == "__main__":
    main()
