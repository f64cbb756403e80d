"""Force allocation: constraints met, bounds kept, no worse than scipy SLSQP, best effort out of reach."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from baselines import ForceAllocator
from baselines.allocation import solve_with_slsqp


@pytest.fixture(scope="module")
def system() -> eddy_gym.CoilSystem:
    return eddy_gym.load_system("5coil")


@pytest.fixture(scope="module")
def allocator(system, alpha=-2.2350686) -> ForceAllocator:
    return ForceAllocator(system, alpha)


def feasible_problems(system, alpha, n, seed=0):
    """Forces of random currents (reachable by construction) at random points, with random references."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        p = system.workspace_center + rng.uniform(-0.012, 0.012, 3)
        i_true = rng.uniform(-80, 80, system.n_coils)
        fd = system.force(p, i_true, alpha)
        ref = i_true + rng.normal(scale=15.0, size=system.n_coils)
        yield p, fd, np.clip(ref, -100, 100)


def test_solutions_meet_the_force_and_the_bounds(system, allocator) -> None:
    alpha = allocator.alpha
    for p, fd, ref in feasible_problems(system, alpha, 60):
        r = allocator.solve(p, fd, reference=ref, initial=ref)
        assert r.success
        assert np.all(np.abs(r.currents) <= 100.0 + 1e-12)
        true_residual = np.linalg.norm(system.force(p, r.currents, alpha) - fd)  # independent numpy model
        assert true_residual <= max(1e-9, 1e-6 * np.linalg.norm(fd))
        assert r.residual == pytest.approx(true_residual, abs=1e-12)
        assert r.objective == pytest.approx(float((r.currents - ref) @ (r.currents - ref)), rel=1e-9)


def test_no_worse_than_scipy_slsqp(system, allocator) -> None:
    alpha = allocator.alpha
    ours_ok = theirs_ok = better_or_equal = compared = 0
    for p, fd, ref in feasible_problems(system, alpha, 40, seed=1):
        r = allocator.solve(p, fd, reference=ref, initial=ref)
        x, res = solve_with_slsqp(system, alpha, p, fd, ref, ref, max_iter=200)
        ok = res <= max(1e-9, 1e-6 * np.linalg.norm(fd))
        ours_ok += r.success
        theirs_ok += ok
        if r.success and ok:
            compared += 1
            better_or_equal += r.objective <= float((x - ref) @ (x - ref)) * (1 + 1e-6) + 1e-9
    assert ours_ok >= theirs_ok
    assert better_or_equal >= 0.95 * compared and compared >= 30


def test_out_of_reach_is_best_effort_and_flagged(system, allocator) -> None:
    p = system.workspace_center
    fd = np.array([0.0, 0.0, -2e-3])  # 2 mN down: far beyond the array
    r = allocator.solve(p, fd, reference=np.zeros(5), initial=np.full(5, 10.0))
    assert not r.success and np.all(np.isfinite(r.currents)) and np.all(np.abs(r.currents) <= 100)
    achieved = system.force(p, r.currents, allocator.alpha)
    assert r.residual == pytest.approx(np.linalg.norm(achieved - fd), rel=1e-9)
    assert achieved[2] < -50e-6  # pushes down as hard as it can, not zero


def test_never_nan_from_zero_currents_where_the_force_jacobian_vanishes(system, allocator) -> None:
    p, fd = system.workspace_center, np.array([0.0, 0.0, 56e-6])
    assert np.linalg.norm(system.force(p, np.zeros(5), allocator.alpha) - fd) > 1e-6  # zero is not a solution
    r = allocator.solve(p, fd, reference=np.zeros(5), initial=np.zeros(5))
    assert np.all(np.isfinite(r.currents)) and r.success and r.iterations > 0
    assert np.all(np.abs(r.currents) <= 100.0 + 1e-12)
    np.testing.assert_allclose(system.force(p, r.currents, allocator.alpha), fd, rtol=0, atol=1e-9)


def test_zero_force_is_reached_from_a_start_that_pushes(system, allocator) -> None:
    """Asked for no force with currents that push: the solver must move them onto F = 0, near the reference."""
    alpha = allocator.alpha
    rng = np.random.default_rng(7)
    fd = np.zeros(3)
    compared = 0
    for _ in range(5):
        p = system.workspace_center + rng.uniform(-0.01, 0.01, 3)
        ref = rng.uniform(-60, 60, system.n_coils)
        pushed = np.linalg.norm(system.force(p, ref, alpha))
        assert pushed > 1e-6  # the warm start is far from a solution: ~uN of force where none is wanted
        r = allocator.solve(p, fd, reference=ref, initial=ref)
        assert r.success and r.iterations > 0 and np.all(np.isfinite(r.currents))
        assert np.all(np.abs(r.currents) <= 100.0 + 1e-12)
        achieved = system.force(p, r.currents, alpha)  # independent numpy model
        assert np.linalg.norm(achieved) <= 1e-9
        assert r.residual == pytest.approx(np.linalg.norm(achieved), abs=1e-12)
        # it moved to a zero-force point no farther from the reference than scipy's SLSQP finds from the same start
        x, res = solve_with_slsqp(system, alpha, p, fd, ref, ref, max_iter=200)
        assert np.abs(r.currents - ref).max() > 1e-3
        if res <= 1e-9:
            assert r.objective <= float((x - ref) @ (x - ref)) * (1 + 1e-6) + 1e-9
            compared += 1
    assert compared >= 3


def test_qpsolvers_fallback_agrees_with_the_compiled_kkt(system) -> None:
    import qpsolvers

    backend = next(b for b in ("daqp", "quadprog", "proxqp") if b in qpsolvers.available_solvers)  # dense backends
    kkt = ForceAllocator(system, -2.2350686)
    generic = ForceAllocator(system, -2.2350686, solver=f"qpsolvers:{backend}", n_fallback_starts=0)
    agreed = 0
    for p, fd, ref in feasible_problems(system, -2.2350686, 8, seed=3):
        a = kkt.solve(p, fd, reference=ref, initial=ref)
        b = generic.solve(p, fd, reference=ref, initial=ref)
        if b.success:
            np.testing.assert_allclose(b.currents, a.currents, atol=1e-4)
            agreed += 1
    assert agreed >= 6


def test_bad_arguments(system) -> None:
    with pytest.raises(ValueError, match="unknown solver 'cvx'"):
        ForceAllocator(system, -2.2, solver="cvx")
    with pytest.raises(ValueError, match="positive definite"):
        ForceAllocator(system, -2.2, weights=[1, 1, 1, 1, -1])
    with pytest.raises(ValueError, match="finite 3-vectors"):
        ForceAllocator(system, -2.2).solve([0, 0, np.nan], [0, 0, 1e-5])
    with pytest.raises(ValueError, match=r"stall_iterations must be an integer >= 0 .*got -1"):
        ForceAllocator(system, -2.2, stall_iterations=-1)


def test_a_stalled_start_ends_early_and_no_answer_gets_worse(system, allocator) -> None:
    """Requests of 10-400 uN at random points, many out of reach, from no, zero and random warm starts:
    with the stall test every request that succeeded still succeeds with the same currents to the last
    bit, a failed one with a non-zero warm start gives the same best effort (it starts from the warm
    start), one without reaches as small a residual; and the failed requests take far fewer SQP
    iterations."""
    plain = ForceAllocator(system, allocator.alpha, stall_iterations=0)
    rng = np.random.default_rng(11)
    ws = system.workspace
    failed = succeeded = 0
    iterations = [0, 0]
    for _ in range(150):
        p = ws[:, 0] + (ws[:, 1] - ws[:, 0]) * (0.1 + 0.8 * rng.random(3))
        d = rng.normal(size=3)
        fd = d / np.linalg.norm(d) * rng.uniform(10e-6, 400e-6)
        kind = int(rng.integers(3))
        warm = None if kind == 0 else (np.zeros(5) if kind == 1 else rng.uniform(-60, 60, 5))
        new, old = allocator.solve(p, fd, initial=warm), plain.solve(p, fd, initial=warm)
        assert new.success == old.success
        if old.success:
            succeeded += 1
            np.testing.assert_array_equal(new.currents, old.currents)
            continue
        failed += 1
        iterations[0] += new.iterations
        iterations[1] += old.iterations
        if kind == 2:
            np.testing.assert_array_equal(new.currents, old.currents)
        assert new.residual <= old.residual * (1 + 1e-9) + 1e-15, (new.residual, old.residual)
    assert succeeded >= 50 and failed >= 30  # both kinds are exercised
    assert iterations[0] < 0.6 * iterations[1], iterations


def test_the_compiled_controller_takes_the_allocators_stall_setting() -> None:
    from baselines import PidSqpPolicy
    from baselines.controller_rows import ControllerRows

    policy = PidSqpPolicy("5coil")
    assert policy.allocator.stall_iterations == 3
    policy.allocator.stall_iterations = 0
    assert ControllerRows(policy).settings["stall"][0] == 0


def test_a_start_at_zero_current_is_a_failed_start_not_an_error(alpha: float) -> None:
    """At I = 0 the force has no linearisation; the allocator moves on to its other starts."""
    allocator = ForceAllocator("5coil", alpha)
    p, fd = np.array([-0.0024, -0.0005, 0.0248]), np.array([-93e-6, 50e-6, -16e-6])
    result = allocator.solve(p, fd, reference=np.zeros(5), initial=np.zeros(5))
    assert result.success and np.isfinite(result.currents).all() and result.iterations > 0
    np.testing.assert_allclose(allocator.force(p, result.currents), fd, atol=1e-9)
