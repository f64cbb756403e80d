"""What a result's arithmetic ran on: the CPU, the C library, numpy, numba, and each BLAS library
with its thread count.

On one machine a trial's numbers do not depend on the BLAS library, its kernel or its threads
(docs/reproducibility.md); across CPU models and C libraries they may differ in the last bits
(libm's ``exp``, numba's code for the host CPU), and under wide randomization that can move a trial
between lost and kept. Every ``summary.json`` records this, so two results can be compared knowingly.
"""

from __future__ import annotations

import os
import platform
from typing import Any

import numpy as np

__all__ = ["compute_environment"]


def compute_environment() -> dict[str, Any]:
    """The machine, numpy and BLAS libraries this process computes with (``threadpoolctl``'s reading)."""
    from threadpoolctl import threadpool_info

    blas = [
        {
            "library": info.get("internal_api"),
            "version": info.get("version"),
            "threads": info.get("num_threads"),
            "architecture": info.get("architecture"),
        }
        for info in threadpool_info()
        if info.get("user_api") == "blas"
    ]
    libc, libc_version = platform.libc_ver()
    return {
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "libc": f"{libc} {libc_version}".strip(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": _version("numba"),
        "blas": blas,
    }


def _cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo; else what ``platform`` says)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(package: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None
