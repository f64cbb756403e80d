"""Stable islands: each verified independently (force, finite-difference stiffness, local maximality), distinct."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from baselines import stable_islands
from baselines.islands import canonical_sign

W = 56e-6


def fd_stiffness(system, p, i, alpha, h=1e-6):
    return np.stack(
        [(system.force(p + e * h, i, alpha) - system.force(p - e * h, i, alpha)) / (2 * h) for e in np.eye(3)], axis=1
    )


def project_to_force(system, p, i, alpha, fd, iters=30):
    """Gauss-Newton min-norm correction back onto F(I) = fd (independent of the code under test)."""
    for _ in range(iters):
        r = system.force(p, i, alpha) - fd
        j = system.force_jacobian_currents(p, i, alpha)
        i = i - j.T @ np.linalg.solve(j @ j.T, r)
    return i


@pytest.fixture(scope="module")
def five_islands(alpha=-2.2350686):
    s = eddy_gym.load_system("5coil")
    return s, stable_islands(s, s.workspace_center, [0, 0, W], alpha, warm=False)


def test_at_least_eight_distinct_islands_at_the_five_coil_centre(five_islands) -> None:
    s, islands = five_islands
    assert len(islands) >= 8  # 16+ when I and -I are counted apart
    cur = np.array([isl.currents for isl in islands])
    for a in range(len(cur)):
        for b in range(a + 1, len(cur)):
            assert np.abs(cur[a] - cur[b]).max() > 1.0
            assert np.abs(cur[a] + cur[b]).max() > 1.0  # I and -I are one island, never listed twice
    margins = [isl.margin for isl in islands]
    # by margin, largest first; margins equal to 1e-9 N/m (the array's symmetric islands) by their currents
    for a, b in zip(islands, islands[1:]):
        assert a.margin >= b.margin - 1e-9
        if abs(a.margin - b.margin) < 1e-10:
            assert tuple(a.currents) < tuple(b.currents)
    assert sum(abs(m - margins[0]) < 1e-10 for m in margins) >= 2  # the symmetric ties the order resolves


def test_each_island_is_verified_independently(five_islands, alpha) -> None:
    s, islands = five_islands
    p = s.workspace_center
    assert len(islands) >= 8
    for isl in islands:
        assert np.all(np.abs(isl.currents) <= 100 + 1e-9)
        np.testing.assert_allclose(s.force(p, isl.currents, alpha), [0, 0, W], atol=1e-12)
        k = fd_stiffness(s, p, isl.currents, alpha)
        eig = np.linalg.eigvalsh(0.5 * (k + k.T))
        assert eig.max() < 0  # restoring in every direction
        np.testing.assert_allclose(eig, isl.stiffness, rtol=1e-5)
        assert isl.margin == pytest.approx(-eig.max(), rel=1e-5)
        np.testing.assert_allclose(s.force(p, -isl.currents, alpha), [0, 0, W], atol=1e-12)  # its mirror too


def test_islands_are_local_maxima_of_the_margin(five_islands, alpha) -> None:
    """Nearby currents that hold the same weight (projected back onto the force) are never more stable."""
    s, islands = five_islands
    p = s.workspace_center
    fd = np.array([0, 0, W])
    rng = np.random.default_rng(0)
    assert len(islands) >= 4
    checked = 0
    for isl in islands[:4]:
        for _ in range(10):
            moved = np.clip(isl.currents + rng.normal(scale=1.0, size=5), -100, 100)
            moved = project_to_force(s, p, moved, alpha, fd)
            # the projection converged: the comparison is between currents that hold the same weight
            np.testing.assert_allclose(s.force(p, moved, alpha), fd, rtol=0, atol=1e-12)
            if np.abs(moved).max() > 100:
                continue  # projected past the current limit: not a competitor
            margin = -np.linalg.eigvalsh(s.force_jacobian_position(p, moved, alpha)).max()
            assert margin <= isl.margin + 1e-6
            checked += 1
    assert checked >= 10  # a good share of the 40 perturbations stay within the limits and were compared


def test_several_islands_at_the_four_coil_centre(alpha) -> None:
    s = eddy_gym.load_system("4coil")
    islands = stable_islands(s, s.workspace_center, [0, 0, W], alpha, warm=False)
    assert len(islands) >= 3
    for isl in islands:
        assert np.linalg.eigvalsh(fd_stiffness(s, s.workspace_center, isl.currents, alpha)).max() < 0


def test_no_island_for_an_impossible_force(alpha) -> None:
    s = eddy_gym.load_system("5coil")
    assert stable_islands(s, s.workspace_center, [0, 0, -5e-3], alpha, n_starts=8) == []


def test_canonical_sign() -> None:
    np.testing.assert_array_equal(canonical_sign(np.array([0.5, -30.0, 10.0])), [-0.5, 30.0, -10.0])
