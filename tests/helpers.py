"""Test helpers that compute reference answers independently of the code under test."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from eddy_gym.calibration import CoilSystem


def stable_currents(system: CoilSystem, position: np.ndarray, weight: float, alpha: float, seed: int = 0) -> np.ndarray:
    """Currents holding ``weight`` (N) at ``position`` with the largest stability margin found.

    SLSQP from random starts on: minimise s subject to F(I) = (0, 0, weight) and
    eig(dF/dp) <= s (mN/m), |I| <= limit.  Independent of any island finder.
    """
    n, lim = system.n_coils, system.current_limit
    rng = np.random.default_rng(seed)
    best, best_margin = None, 0.0
    cons = [
        {"type": "eq", "fun": lambda x: (system.force(position, x[:n], alpha) - [0, 0, weight]) * 1e6},
        {
            "type": "ineq",
            "fun": lambda x: x[-1] - np.linalg.eigvalsh(system.force_jacobian_position(position, x[:n], alpha)) * 1e3,
        },
    ]
    for _ in range(20):
        x0 = np.r_[rng.uniform(-lim, lim, n), 10.0]
        r = minimize(
            lambda x: x[-1],
            x0,
            constraints=cons,
            bounds=[(-lim, lim)] * n + [(-1e3, 1e3)],
            method="SLSQP",
            options={"maxiter": 300},
        )
        if not r.success:
            continue
        i = r.x[:n]
        if np.abs(system.force(position, i, alpha) - [0, 0, weight]).max() > 1e-9:
            continue
        margin = -np.linalg.eigvalsh(system.force_jacobian_position(position, i, alpha)).max()
        if margin > best_margin:
            best, best_margin = i, margin
    if best is None:
        raise AssertionError("no open-loop stable currents found")
    return best


def python_output(code: str, timeout: float = 120.0) -> str:
    """What a fresh Python process running ``code`` prints (stripped); fails on a non-zero exit."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def csv_columns(path) -> dict[str, np.ndarray]:
    """Every column of a numeric CSV by name (empty cells are NaN), read with the csv module."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], [r for r in rows[1:] if r]
    table = np.array([[float(v) if v != "" else np.nan for v in r] for r in body]).reshape(len(body), len(header))
    return {name: table[:, k] for k, name in enumerate(header)}
