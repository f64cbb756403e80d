"""A plain Stable-Baselines3 script, as a new user writes it: its speed with torch's threads, and what it learns.

``gymnasium.make("EddySphere-5coil-v0")`` + ``PPO("MlpPolicy", env)`` with SB3's defaults for
``STEPS`` env steps, run twice in fresh processes: with torch's default thread count and with
``torch.set_num_threads(1)``, then two copies at once of each (as a sweep of two seeds runs them).
Prints the training rates and their ratios, then the episode return
of the one-thread model on nominal cube episodes beside the paper's controller's on the same
episodes (``agents.reward_scale.baseline_returns``).

Run: ``python -m benchmarks.bench_sb3_script`` (needs the ``rl`` or ``test`` extra).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from benchmarks.common import machine

STEPS = 30_000
EPISODES = 2
SEED = 1000

SCRIPT = """
import json, sys, time
import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
import eddy_gym  # noqa: F401

threads, steps, episodes, seed = (int(a) for a in sys.argv[1:5])
if threads:
    torch.set_num_threads(threads)
env = gym.make("EddySphere-5coil-v0")
model = PPO("MlpPolicy", env, seed=0, device="cpu")
model.learn(2048)  # warm-up: the kernels' compilation, torch
t0 = time.perf_counter()
model.learn(steps, reset_num_timesteps=False)
rate = steps / (time.perf_counter() - t0)
returns = []
for k in range(episodes if threads else 0):
    test = gym.make("EddySphere-5coil-v0")
    obs, _ = test.reset(seed=seed + k)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, te, tr, _ = test.step(action)
        total, done = total + float(r), te or tr
    returns.append(total)
print(json.dumps({"threads": torch.get_num_threads(), "rate": rate, "returns": returns}))
"""


def run(threads: int, together: int = 1) -> list[dict]:
    """``together`` copies of the script at once (as a sweep runs seeds), each with ``threads`` (0: torch's default)."""
    episodes = EPISODES if together == 1 else 0
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", SCRIPT, str(threads), str(STEPS), str(episodes), str(SEED)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for _ in range(together)
    ]
    out = []
    for proc in procs:
        stdout, stderr = proc.communicate()
        if proc.returncode:
            raise RuntimeError(stderr[-2000:])
        out.append(json.loads(stdout.strip().splitlines()[-1]))
    return out


def main() -> None:
    from agents.reward_scale import baseline_returns

    print(machine())
    (default,), (one,) = run(0), run(1)
    print(f"plain PPO('MlpPolicy') on gym.make, {STEPS} steps, one process:")
    print(f"  torch default ({default['threads']} threads): {default['rate']:8.0f} steps/s")
    print(f"  torch.set_num_threads(1):  {one['rate']:8.0f} steps/s  ({one['rate'] / default['rate']:.1f}x)")
    pair_default, pair_one = (sum(r["rate"] for r in run(t, together=2)) for t in (0, 1))
    print("two processes at once (as a sweep of two seeds), total:")
    print(f"  torch default: {pair_default:8.0f} steps/s")
    print(f"  one thread:    {pair_one:8.0f} steps/s  ({pair_one / pair_default:.1f}x)")
    paper = baseline_returns("EddySphere-5coil-v0", episodes=EPISODES, seed=SEED)
    print(
        f"  return per nominal cube episode (seeds {SEED}-{SEED + EPISODES - 1}): plain script "
        f"{np.mean(one['returns']):,.0f}, paper's controller {paper.mean():,.0f}"
    )


if __name__ == "__main__":
    main()
