"""The README's main job on an empty numba cache: how long a newcomer's first run takes.

Runs ``eddy-gym evaluate --system 5coil --policy pid-sqp --trajectory cube`` in fresh processes,
each on an empty ``NUMBA_CACHE_DIR`` (a temporary folder), alternating the split compile (the
controller's allocation kernel in a second process, the default) with one process compiling
everything (``EDDY_GYM_COMPILE_HELPER=0``), then once more on the warm cache; prints each wall
time, the medians, and the compile time (cold minus warm) with their ratio.  Every run's trial
CSVs are compared byte for byte with the first run's.

Usage: ``python -m benchmarks.bench_first_run [--rounds 2]`` (about 1.5 min a round on 2 cores).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import machine

MAIN_JOB = ["evaluate", "--system", "5coil", "--policy", "pid-sqp", "--trajectory", "cube"]


def _run(cache: Path, out: Path, split: bool) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env["EDDY_GYM_COMPILE_HELPER"] = "1" if split else "0"
    cmd = [sys.executable, "-m", "eddy_cli", *MAIN_JOB, "--no-progress", "--no-figures", "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=900)
    return time.perf_counter() - t0


def _digest(out: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(out.glob("trial_*.csv")):
        h.update(f.read_bytes())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2, help="cold runs of each kind (default 2)")
    args = parser.parse_args(argv)
    print(f"machine: {machine()}")
    times: dict[str, list[float]] = {"split": [], "one process": []}
    digests = set()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        k = 0
        for r in range(args.rounds):
            for kind in times:
                k += 1
                cache, out = root / f"cache{k}", root / f"out{k}"
                t = _run(cache, out, split=kind == "split")
                digests.add(_digest(out))
                times[kind].append(t)
                print(f"round {r + 1}, empty cache, {kind:11s}: {t:6.1f} s", flush=True)
        warm = _run(cache, root / "warm", split=True)
        digests.add(_digest(root / "warm"))
    print(f"warm cache: {warm:.1f} s")
    med = {kind: float(np.median(v)) for kind, v in times.items()}
    for kind, m in med.items():
        print(f"median, empty cache, {kind:11s}: {m:6.1f} s; compiling (minus the warm run) {m - warm:5.1f} s")
    ratio = (med["one process"] - warm) / max(med["split"] - warm, 1e-9)
    print(f"compile time, one process / split: {ratio:.2f}x (target: at most 20 s of compiling)")
    print("trial CSVs identical in every run" if len(digests) == 1 else f"trial CSVs DIFFER: {len(digests)} versions")


if __name__ == "__main__":
    main()
