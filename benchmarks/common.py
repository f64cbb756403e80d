"""Shared timing helpers for the benchmarks: best-of-N wall time and a machine line."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np


def machine() -> str:
    """One line naming the machine, Python and numpy."""
    return (
        f"{platform.machine()} {platform.processor() or platform.system()}, {os.cpu_count()} cpus, "
        f"Python {platform.python_version()}, numpy {np.__version__}"
    )


def time_call(fn: Callable[[], object], min_time: float = 0.3, repeats: int = 5) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` batches of at least ``min_time`` s each."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_time / repeats:
            break
        n *= 2
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n)
    return float(np.median(samples))
