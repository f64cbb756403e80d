"""Compiled single-point kernels against the numpy physics."""

from __future__ import annotations

import numpy as np

import eddy_gym
from eddy_gym.kernels.fastfield import (
    actuation_at,
    field_gradient_hessian_at,
    force_and_stiffness_at,
    force_at,
    source_arrays,
)

from .conftest import REAL_CALIBRATIONS


def test_compiled_kernels_match_the_numpy_physics(alpha: float, rng: np.random.Generator) -> None:
    for system in (eddy_gym.load_system("5coil"), eddy_gym.load_system(REAL_CALIBRATIONS["OctoMag"])):
        src = source_arrays(system)
        ws = system.workspace
        for _ in range(10):
            p = rng.uniform(ws[:, 0], ws[:, 1])
            i = rng.uniform(-20, 20, system.n_coils)
            args = (p, src.positions, src.moments, src.coil)
            a = system.actuation(p)
            np.testing.assert_allclose(actuation_at(*args, src.n_coils), a, rtol=1e-10, atol=1e-13 * np.abs(a).max())
            b, g, h = system.actuation_derivatives(p)
            b2, g2, h2 = field_gradient_hessian_at(*args, src.n_coils)
            for ours, ref in ((b2, b), (g2, g), (h2, h)):
                np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
            f = system.force(p, i, alpha)
            np.testing.assert_allclose(force_at(*args, i, alpha), f, rtol=1e-9, atol=1e-12 * np.abs(f).max())
            f2, k2 = force_and_stiffness_at(*args, i, alpha)
            k = system.force_jacobian_position(p, i, alpha)
            np.testing.assert_allclose(f2, f, rtol=1e-9, atol=1e-12 * np.abs(f).max())
            np.testing.assert_allclose(k2, k, rtol=1e-9, atol=1e-12 * np.abs(k).max())
