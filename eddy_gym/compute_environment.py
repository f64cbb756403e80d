"""What a result's arithmetic ran on: CPU count, numpy, and each BLAS library with its thread count.

Randomized results depend on it: OpenBLAS's thread count and its CPU-specific kernel change the
last bits of the simulation, and under wide randomization that is enough to move a trial between
lost and kept (docs/results.md). Every ``summary.json`` records it, so two results can be compared
only when they ran alike.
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
    return {
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas": blas,
    }
