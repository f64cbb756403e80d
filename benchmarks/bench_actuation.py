"""Actuation-matrix benchmark: A(p) for one point and for 256 points.

Baselines measured in the same run: magpylib computing only the field (3 of
the 8 rows) of the same dipoles, and a per-coil Python loop over our kernels.
Run: ``python -m benchmarks.bench_actuation``.
"""

from __future__ import annotations

import magpylib as magpy
import numpy as np

import eddy_gym
from benchmarks.common import machine, time_call
from eddy_gym.physics import dipole_field, dipole_gradient, gradient5


def per_coil_loop(system: eddy_gym.CoilSystem, p: np.ndarray) -> np.ndarray:
    pos, mom = system.source_positions, system.source_moments
    cols = []
    for k in range(system.n_coils):
        cols.append(np.concatenate([dipole_field(p, pos[k], mom[k]), gradient5(dipole_gradient(p, pos[k], mom[k]))]))
    return np.stack(cols, axis=-1)


def main() -> None:
    print(f"machine: {machine()}")
    rng = np.random.default_rng(0)
    for name in ("5coil", "4coil"):
        s = eddy_gym.load_system(name)
        p1 = s.workspace_center
        p256 = rng.uniform(s.workspace[:, 0], s.workspace[:, 1], (256, 3))
        coll = magpy.Collection(
            [magpy.misc.Dipole(moment=m, position=q) for q, m in zip(s.source_positions, s.source_moments)]
        )
        t1 = time_call(lambda: s.actuation(p1))
        t256 = time_call(lambda: s.actuation(p256))
        t_loop = time_call(lambda: per_coil_loop(s, p1))
        t_mp1 = time_call(lambda: coll.getB(p1))
        t_mp256 = time_call(lambda: coll.getB(p256))
        print(
            f"{name}: actuation(p), 1 point   {t1 * 1e6:8.1f} us   "
            f"(per-coil loop {t_loop * 1e6:.1f} us: {t_loop / t1:.1f}x; magpylib B only {t_mp1 * 1e6:.1f} us: {t_mp1 / t1:.1f}x)"
        )
        print(
            f"{name}: actuation(p), 256 points {t256 * 1e6:8.1f} us = {t256 / 256 * 1e6:.2f} us/point "
            f"(batching gains {256 * t1 / t256:.0f}x; magpylib B only {t_mp256 * 1e6:.1f} us: {t_mp256 / t256:.1f}x)"
        )


if __name__ == "__main__":
    main()
