"""The compiled island search's SQP, checked against scipy's SLSQP and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

import eddy_gym
from baselines import PidSqpPolicy, stable_islands
from baselines.islands import StabilityModel, _random_starts, maximise_margin
from baselines.margin_kernel import (
    CONVERGED,
    MAX_ITERATIONS,
    QP_INFEASIBLE,
    _constraints,
    _qp,
    island_candidates,
    margin_sqp,
    stiffness_of,
)
from baselines.scaling import SOLVER_UNITS_PER_N_PER_M, SOLVER_UNITS_PER_NEWTON
from eddy_gym.tasks.trajectories import make_trajectory

W = 56e-6
FD = np.array([0.0, 0.0, W]) * SOLVER_UNITS_PER_NEWTON  # uN
ROUNDING_A = 1e-4 + 1e-9  # one unit of the islands' rounding


@pytest.fixture(scope="module", params=["5coil", "4coil"])
def system(request):
    s = eddy_gym.load_system(request.param)
    return s, PidSqpPolicy(s).model.alpha


def cube_points(s, k: int) -> list[np.ndarray]:
    traj = make_trajectory("cube", s.workspace)
    return list(traj.position(np.linspace(0.0, traj.duration, k + 2)[1:-1]))


def test_the_subproblem_solver_solves_random_convex_qps() -> None:
    """The KKT conditions hold (for a strictly convex QP they make the solution the unique one),
    and scipy's SLSQP, where it converges, agrees."""
    rng = np.random.default_rng(1)
    compared = 0
    for _ in range(20):
        nv, meq, mi = 6, 3, 8
        r = rng.normal(size=(nv, nv))
        b = r @ r.T + 0.1 * np.eye(nv)
        g = rng.normal(size=nv)
        a = rng.normal(size=(meq + mi, nv))
        x_feasible = rng.normal(size=nv)
        rhs = a @ x_feasible
        rhs[meq:] -= rng.uniform(0.0, 1.0, mi)  # a feasible point with some slack: a feasible problem
        d, u, status = _qp(b, g, a, rhs, meq)
        assert status == 0
        np.testing.assert_allclose(b @ d + g, a.T @ u, atol=1e-9)  # stationarity
        np.testing.assert_allclose(a[:meq] @ d, rhs[:meq], atol=1e-9)
        slack = a[meq:] @ d - rhs[meq:]
        assert slack.min() > -1e-9 and u[meq:].min() >= -1e-12  # primal and dual feasibility
        np.testing.assert_allclose(u[meq:] * slack, 0.0, atol=1e-9)  # complementarity
        assert (slack < 1e-9).any()  # some inequality is active: the test exercises the active set
        ref = minimize(
            lambda x: 0.5 * x @ b @ x + g @ x,
            x_feasible,
            jac=lambda x: b @ x + g,
            method="SLSQP",
            constraints=[
                {"type": "eq", "fun": lambda x: a[:meq] @ x - rhs[:meq], "jac": lambda x: a[:meq]},
                {"type": "ineq", "fun": lambda x: a[meq:] @ x - rhs[meq:], "jac": lambda x: a[meq:]},
            ],
            options={"ftol": 1e-12, "maxiter": 500},
        )
        if ref.success:
            np.testing.assert_allclose(d, ref.x, atol=1e-5)
            compared += 1
    assert compared >= 15


def test_the_subproblem_leaves_out_a_dependent_constraint_that_holds_and_refuses_one_that_cannot() -> None:
    rng = np.random.default_rng(4)
    r = rng.normal(size=(6, 6))
    b = r @ r.T + 0.1 * np.eye(6)
    g = rng.normal(size=6)
    a = rng.normal(size=(3, 6))
    rhs = rng.normal(size=3)
    d_ref, u_ref, status = _qp(b, g, a, rhs, 3)
    assert status == 0
    # the third equality twice over (a symmetric island's vanishing gradient is this case): the
    # copy is left out, and the answer is the one without it
    d, u, status = _qp(b, g, np.vstack([a, a[2:]]), np.r_[rhs, rhs[2]], 4)
    assert status == 0
    np.testing.assert_allclose(d, d_ref, atol=1e-9)
    np.testing.assert_allclose(b @ d + g, np.vstack([a, a[2:]]).T @ u, atol=1e-9)
    # the same normal with another bound: no step can meet both
    d, u, status = _qp(b, g, np.vstack([a, a[2:]]), np.r_[rhs, rhs[2] + 1.0], 4)
    assert status == QP_INFEASIBLE


def test_the_constraint_jacobians_match_finite_differences(system) -> None:
    s, alpha = system
    p = cube_points(s, 1)[0]
    model = StabilityModel(s, p, alpha)
    rng = np.random.default_rng(2)
    x = np.r_[rng.uniform(-60, 60, s.n_coils), 3.0]
    c, jac = _constraints(model.q, model.m, FD, x)
    eig = np.linalg.eigvalsh(model.stiffness(x[:-1]))
    assert np.min(np.diff(eig)) > 1e-3  # distinct eigenvalues: the eigenvalue constraints are smooth here
    np.testing.assert_allclose(c[:3], model.force(x[:-1]) - FD, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(c[3:], -eig - x[-1], rtol=1e-10, atol=1e-9)
    h = 1e-5
    num = np.stack(
        [
            (_constraints(model.q, model.m, FD, x + h * e)[0] - _constraints(model.q, model.m, FD, x - h * e)[0])
            / (2 * h)
            for e in np.eye(len(x))
        ],
        axis=1,
    )
    np.testing.assert_allclose(jac, num, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(stiffness_of(model.m, x[:-1]), model.stiffness(x[:-1]), rtol=1e-12, atol=1e-12)


def test_every_island_found_is_a_maximum_slsqp_stays_at(system) -> None:
    """scipy's SLSQP, started at each island the compiled search returns, does not move off it."""
    s, alpha = system
    for p in cube_points(s, 2):
        islands = stable_islands(s, p, [0, 0, W], alpha, n_starts=32, warm=False)
        assert islands
        model = StabilityModel(s, p, alpha)
        for isl in islands:
            t0 = isl.margin * SOLVER_UNITS_PER_N_PER_M
            with threadpool_limits(limits=1):
                res = maximise_margin(model, FD, np.r_[isl.currents, t0], s.current_limit)
            assert res.success
            assert np.abs(res.x[:-1] - isl.currents).max() <= 1e-3  # its rounding moved it by < 1e-4 A
            assert res.x[-1] == pytest.approx(t0, abs=1e-4)  # mN/m: the rounding moves the margin a little


def test_the_stiffest_island_is_the_slsqp_multistarts(system) -> None:
    """From the same 64 starts, SLSQP's multistart and the compiled one agree on the stiffest island."""
    s, alpha = system
    starts = _random_starts(s.n_coils, float(s.current_limit), 64, 0)
    for p in cube_points(s, 2):
        model = StabilityModel(s, p, alpha)
        best_ref = None
        with threadpool_limits(limits=1):
            for x0 in starts:
                res = maximise_margin(model, FD, np.array(x0), s.current_limit)
                if res.success and (best_ref is None or res.x[-1] > best_ref.x[-1]):
                    best_ref = res
        assert best_ref is not None
        ours = stable_islands(s, p, [0, 0, W], alpha, warm=False)[0]
        assert ours.margin * SOLVER_UNITS_PER_N_PER_M == pytest.approx(best_ref.x[-1], abs=1e-4)
        ref_currents = best_ref.x[:-1] * np.sign(best_ref.x[:-1] @ ours.currents)  # I and -I are one island
        assert np.abs(ref_currents - ours.currents).max() <= 1e-3


def test_starts_converge_at_the_symmetric_five_coil_centre() -> None:
    """At the centre a force component's gradient vanishes at the symmetric islands: the search must
    still end its starts (as converged), not run them to the iteration limit."""
    s = eddy_gym.load_system("5coil")
    alpha = PidSqpPolicy(s).model.alpha
    model = StabilityModel(s, s.workspace_center, alpha)
    starts = _random_starts(s.n_coils, float(s.current_limit), 64, 0)
    out = np.empty(s.n_coils + 1)
    statuses = [margin_sqp(model.q, model.m, FD, x0.copy(), s.current_limit, MAX_ITERATIONS, out)[0] for x0 in starts]
    assert sum(st == CONVERGED for st in statuses) >= 60
    # and they end on the islands SLSQP finds there: the same stiffest, the same margins
    ours = stable_islands(s, s.workspace_center, [0, 0, W], alpha)
    with threadpool_limits(limits=1):
        ref = [maximise_margin(model, FD, np.array(x0), s.current_limit) for x0 in starts]
    ref_margins = np.array([r.x[-1] for r in ref if r.success])
    assert ref_margins.max() == pytest.approx(ours[0].margin * SOLVER_UNITS_PER_N_PER_M, abs=1e-4)
    matched = [np.abs(ref_margins - i.margin * SOLVER_UNITS_PER_N_PER_M).min() < 1e-4 for i in ours]
    assert len(ours) >= 8 and sum(matched) >= len(ours) - 1


def test_each_start_ends_where_it_would_alone() -> None:
    """A start's end point depends on that start only (not on the others, nor their order)."""
    s = eddy_gym.load_system("5coil")
    alpha = PidSqpPolicy(s).model.alpha
    model = StabilityModel(s, cube_points(s, 1)[0], alpha)
    starts = np.array(_random_starts(s.n_coils, float(s.current_limit), 12, 3))
    ends, ok = island_candidates(model.q, model.m, FD, starts, s.current_limit, MAX_ITERATIONS)
    rev, ok_rev = island_candidates(model.q, model.m, FD, starts[::-1].copy(), s.current_limit, MAX_ITERATIONS)
    np.testing.assert_array_equal(ends, rev[::-1])
    np.testing.assert_array_equal(ok, ok_rev[::-1])
    x = np.empty(s.n_coils + 1)
    status, _ = margin_sqp(model.q, model.m, FD, starts[5].copy(), s.current_limit, MAX_ITERATIONS, x)
    np.testing.assert_array_equal(x, ends[5])
    assert (status == CONVERGED) == ok[5]
