"""Point-dipole field, gradient and Hessian against magpylib and finite differences."""

from __future__ import annotations

import magpylib as magpy
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eddy_gym.physics import dipole_field, dipole_gradient, dipole_hessian

vec = st.tuples(*[st.floats(-1, 1) for _ in range(3)]).map(np.array)


def random_case(rng: np.random.Generator, n: int = 50):
    points = rng.uniform(-0.05, 0.05, (n, 3))
    sources = rng.uniform(-0.15, 0.15, (n, 3)) + np.array([0.0, 0.0, 0.2])
    moments = rng.normal(size=(n, 3))
    return points, sources, moments


def fd_gradient(f, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences: out[..., j] = d f / d p_j."""
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((f(p + e) - f(p - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_field_matches_magpylib_dipole(rng: np.random.Generator) -> None:
    points, sources, moments = random_case(rng)
    ours = dipole_field(points, sources, moments)
    for k in range(len(points)):
        ref = magpy.misc.Dipole(moment=moments[k], position=sources[k]).getB(points[k])
        np.testing.assert_allclose(ours[k], ref, rtol=1e-10, atol=1e-20)


def test_gradient_matches_finite_differences_of_magpylib(rng: np.random.Generator) -> None:
    points, sources, moments = random_case(rng, 10)
    grads = dipole_gradient(points, sources, moments)
    for k in range(len(points)):
        src = magpy.misc.Dipole(moment=moments[k], position=sources[k])
        fd = fd_gradient(lambda p: src.getB(p), points[k])
        np.testing.assert_allclose(grads[k], fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())


def test_gradient_carries_the_moment_magnitude() -> None:
    # The paper's point-dipole gradient formula uses unit vectors; the gradient must scale linearly with |m|.
    p, s = np.array([0.01, 0.02, 0.03]), np.zeros(3)
    m = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(dipole_gradient(p, s, 7.5 * m), 7.5 * dipole_gradient(p, s, m), rtol=1e-14)


def test_hessian_matches_finite_differences_of_gradient(rng: np.random.Generator) -> None:
    points, sources, moments = random_case(rng, 20)
    h = dipole_hessian(points, sources, moments)
    for k in range(len(points)):
        fd = fd_gradient(lambda p: dipole_gradient(p, sources[k], moments[k]), points[k])
        np.testing.assert_allclose(h[k], fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())


@settings(max_examples=200, deadline=None)
@given(p=vec, m=vec)
def test_gradient_is_symmetric_and_traceless(p: np.ndarray, m: np.ndarray) -> None:
    point = p * 0.05 + np.array([0.0, 0.0, 0.12])
    g = dipole_gradient(point, np.zeros(3), m)
    scale = np.abs(g).max() + 1e-300
    assert np.allclose(g, g.T, atol=1e-12 * scale)
    assert abs(np.trace(g)) <= 1e-12 * scale


@settings(max_examples=100, deadline=None)
@given(p=vec, m=vec)
def test_hessian_is_fully_symmetric_and_traceless(p: np.ndarray, m: np.ndarray) -> None:
    point = p * 0.05 + np.array([0.0, 0.0, 0.12])
    h = dipole_hessian(point, np.zeros(3), m)
    scale = np.abs(h).max() + 1e-300
    for axes in [(1, 0, 2), (0, 2, 1), (2, 1, 0)]:
        assert np.allclose(h, h.transpose(axes), atol=1e-12 * scale)
    assert np.allclose(np.einsum("ijj->i", h), 0.0, atol=1e-12 * scale)


def test_kernels_broadcast_points_against_sources(rng: np.random.Generator) -> None:
    points = rng.uniform(-0.02, 0.02, (7, 1, 3))
    sources = rng.uniform(0.1, 0.2, (4, 3))
    moments = rng.normal(size=(4, 3))
    b = dipole_field(points, sources, moments)
    g = dipole_gradient(points, sources, moments)
    h = dipole_hessian(points, sources, moments)
    assert b.shape == (7, 4, 3) and g.shape == (7, 4, 3, 3) and h.shape == (7, 4, 3, 3, 3)
    np.testing.assert_allclose(b[3, 2], dipole_field(points[3, 0], sources[2], moments[2]))


def test_field_at_the_source_is_nan_not_an_exception() -> None:
    b = dipole_field(np.zeros((2, 3)), np.array([[0, 0, 0], [0, 0, 1.0]]), [0, 0, 1.0])
    assert np.all(np.isnan(b[0])) and np.all(np.isfinite(b[1]))


def test_shape_errors_are_clear() -> None:
    with pytest.raises(ValueError, match="3-vector"):
        dipole_field(np.zeros(2), np.zeros(2), np.zeros(2))
