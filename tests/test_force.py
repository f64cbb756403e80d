"""Induced-dipole force: against finite differences of (alpha/2)|B|^2, conventions, Jacobians."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eddy_gym
from eddy_gym.physics import force_matrix, gradient5, gradient_from5, induced_force

currents = st.lists(st.floats(-100, 100), min_size=5, max_size=5).map(np.array)
offsets = st.lists(st.floats(-0.02, 0.02), min_size=3, max_size=3).map(np.array)


def fd(f, x: np.ndarray, h: float) -> np.ndarray:
    cols = []
    for j in range(len(x)):
        e = np.zeros(len(x))
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_force_matrix_times_g5_is_gradient_times_field(rng: np.random.Generator) -> None:
    for _ in range(20):
        b = rng.normal(size=3)
        g = rng.normal(size=(3, 3))
        g = g + g.T
        g -= np.eye(3) * np.trace(g) / 3
        np.testing.assert_allclose(force_matrix(b) @ gradient5(g), g @ b, rtol=1e-12)
        np.testing.assert_allclose(gradient_from5(gradient5(g)), g, rtol=1e-12, atol=1e-15)


def test_force_is_half_alpha_gradient_of_field_squared(
    five_coil: eddy_gym.CoilSystem, alpha: float, rng: np.random.Generator
) -> None:
    for _ in range(10):
        p = five_coil.workspace_center + rng.uniform(-0.015, 0.015, 3)
        i = rng.uniform(-100, 100, 5)
        energy_grad = fd(lambda q: 0.5 * alpha * np.sum(five_coil.field(q, i) ** 2), p, 1e-6)
        f = five_coil.force(p, i, alpha)
        np.testing.assert_allclose(f, energy_grad, rtol=1e-6, atol=1e-9 * np.abs(f).max())


def test_paper_convention_is_exactly_twice_the_correct_force(
    five_coil: eddy_gym.CoilSystem, alpha: float, rng: np.random.Generator
) -> None:
    p = rng.uniform(-0.02, 0.02, (30, 3)) + five_coil.workspace_center
    i = rng.uniform(-100, 100, (30, 5))
    correct = five_coil.force(p, i, alpha)
    paper = five_coil.force(p, i, alpha, convention="paper")
    assert np.array_equal(paper, 2.0 * correct)


def test_unknown_convention_lists_choices(five_coil: eddy_gym.CoilSystem, alpha: float) -> None:
    with pytest.raises(ValueError, match=r"'exact'.*\['correct', 'paper'\]"):
        five_coil.force(five_coil.workspace_center, np.ones(5), alpha, convention="exact")


def test_sphere_is_pushed_toward_low_field(five_coil: eddy_gym.CoilSystem, alpha: float) -> None:
    # Only coil 5 (below) on: the field falls off upward, so the force points up (+z).
    f = five_coil.force(five_coil.workspace_center, [0, 0, 0, 0, 80.0], alpha)
    assert f[2] > 0 and abs(f[0]) < 1e-12 and abs(f[1]) < 1e-12


def test_force_jacobian_wrt_currents_matches_finite_differences(
    bundled: eddy_gym.CoilSystem, alpha: float, rng: np.random.Generator
) -> None:
    n = bundled.n_coils
    for _ in range(10):
        p = bundled.workspace_center + rng.uniform(-0.015, 0.015, 3)
        i = rng.uniform(-100, 100, n)
        jac = bundled.force_jacobian_currents(p, i, alpha)
        ref = fd(lambda c: bundled.force(p, c, alpha), i, 1e-3)
        assert jac.shape == (3, n)
        np.testing.assert_allclose(jac, ref, rtol=1e-7, atol=1e-10 * np.abs(ref).max())


def test_force_jacobian_wrt_position_matches_finite_differences(
    bundled: eddy_gym.CoilSystem, alpha: float, rng: np.random.Generator
) -> None:
    n = bundled.n_coils
    for convention in ("correct", "paper"):
        p = bundled.workspace_center + rng.uniform(-0.015, 0.015, 3)
        i = rng.uniform(-100, 100, n)
        jac = bundled.force_jacobian_position(p, i, alpha, convention)
        ref = fd(lambda q: bundled.force(q, i, alpha, convention), p, 1e-6)
        np.testing.assert_allclose(jac, ref, rtol=1e-6, atol=1e-8 * np.abs(ref).max())
        # the Hessian of a potential: symmetric
        np.testing.assert_allclose(jac, jac.T, rtol=1e-10, atol=1e-14 * np.abs(jac).max())


@settings(max_examples=100, deadline=None)
@given(i=currents, dp=offsets)
def test_force_is_even_and_quadratic_in_currents(i: np.ndarray, dp: np.ndarray) -> None:
    system = eddy_gym.load_system("5coil")
    p = system.workspace_center + dp
    f = system.force(p, i, -2.235)
    scale = np.abs(f).max() + 1e-30
    assert np.allclose(system.force(p, -i, -2.235), f, rtol=1e-12, atol=1e-12 * scale)
    assert np.allclose(system.force(p, 0.5 * i, -2.235), 0.25 * f, rtol=1e-12, atol=1e-12 * scale)


def test_batched_force_matches_single_point(
    five_coil: eddy_gym.CoilSystem, alpha: float, rng: np.random.Generator
) -> None:
    p = rng.uniform(-0.02, 0.02, (4, 6, 3)) + five_coil.workspace_center
    i = rng.uniform(-100, 100, (4, 6, 5))
    f = five_coil.force(p, i, alpha)
    jp = five_coil.force_jacobian_position(p, i, alpha)
    ji = five_coil.force_jacobian_currents(p, i, alpha)
    assert f.shape == (4, 6, 3) and jp.shape == (4, 6, 3, 3) and ji.shape == (4, 6, 3, 5)
    np.testing.assert_allclose(f[2, 3], five_coil.force(p[2, 3], i[2, 3], alpha), rtol=1e-13)
    np.testing.assert_allclose(jp[1, 5], five_coil.force_jacobian_position(p[1, 5], i[1, 5], alpha), rtol=1e-12)
    np.testing.assert_allclose(ji[0, 0], five_coil.force_jacobian_currents(p[0, 0], i[0, 0], alpha), rtol=1e-12)


def test_induced_force_kernel_matches_system(five_coil: eddy_gym.CoilSystem, alpha: float) -> None:
    p, i = five_coil.workspace_center, np.array([10.0, -20, 30, -40, 50])
    f = induced_force(five_coil.field(p, i), five_coil.gradient5(p, i), alpha)
    np.testing.assert_allclose(f, five_coil.force(p, i, alpha), rtol=1e-14)
