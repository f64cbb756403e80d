"""The open-loop planner's cache: keyed by everything a plan depends on, bounded, and immune to callers."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest

import eddy_gym
from baselines import planner, stable_islands
from baselines.planner import CurrentPlan, plan_open_loop
from eddy_gym.calibration import Coil, CoilSystem
from eddy_gym.tasks.trajectories import Trajectory, hold

W = 56e-6
STEP = 5.0  # four plan points on an 11 s hold: each plan takes a fraction of a second


@pytest.fixture(autouse=True)
def empty_cache(monkeypatch: pytest.MonkeyPatch) -> OrderedDict:
    """Each test starts from an empty cache of its own and leaves the module's cache as it was."""
    cache: OrderedDict = OrderedDict()
    monkeypatch.setattr(planner, "_CACHE", cache)
    return cache


@pytest.fixture(scope="module")
def system() -> CoilSystem:
    return eddy_gym.load_system("5coil")


@pytest.fixture(scope="module")
def short_hold(system: CoilSystem) -> Trajectory:
    return hold(system.workspace, duration=11.0)


def uncached(system: CoilSystem, traj: Trajectory, alpha: float, **kwargs: float) -> CurrentPlan:
    """A default-start plan computed afresh: the cache is emptied first and restored after."""
    saved = planner._CACHE.copy()
    planner._CACHE.clear()
    try:
        return plan_open_loop(system, traj, alpha, **kwargs)
    finally:
        planner._CACHE.clear()
        planner._CACHE.update(saved)


def assert_same_plan(a: CurrentPlan, b: CurrentPlan) -> None:
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_allclose(a.currents, b.currents, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.margins, b.margins, rtol=1e-9)


def with_current_limit(system: CoilSystem, limit: float) -> CoilSystem:
    return CoilSystem(system.name, system.coils, current_limit=limit, workspace=system.workspace)


def test_an_explicit_start_plan_is_not_returned_by_a_later_default_call(system, short_hold, alpha) -> None:
    islands = stable_islands(system, short_hold.start, [0, 0, W], alpha, warm=False)
    assert len(islands) >= 2
    other = plan_open_loop(system, short_hold, alpha, step=STEP, start=islands[1].currents)
    np.testing.assert_allclose(other.currents[0], islands[1].currents, atol=1.0)  # it did start from there
    default = plan_open_loop(system, short_hold, alpha, step=STEP)
    fresh = uncached(system, short_hold, alpha, step=STEP)
    assert_same_plan(default, fresh)
    np.testing.assert_allclose(default.currents[0], islands[0].currents, atol=1.0)  # the stiffest island
    assert np.abs(default.currents[0] - other.currents[0]).max() > 1.0


def test_systems_differing_only_in_current_limit_get_their_own_plans(system, short_hold, alpha) -> None:
    full = plan_open_loop(system, short_hold, alpha, step=STEP)
    limited_system = with_current_limit(system, 60.0)
    limited = plan_open_loop(limited_system, short_hold, alpha, step=STEP)
    assert np.abs(full.currents).max() > 60.0 + 1e-6  # the 100 A plan would break the 60 A limit
    assert np.abs(limited.currents).max() <= 60.0 + 1e-9
    assert_same_plan(limited, uncached(limited_system, short_hold, alpha, step=STEP))


def two_mappings(system: CoilSystem) -> tuple[CoilSystem, CoilSystem]:
    """Two 5-coil systems with the same six sources in the same order; the extra one belongs to coil 0 or to coil 1."""
    coils = list(system.coils)
    s0, s1 = coils[0].sources[0], coils[1].sources[0]
    extra = type(s1)("Src_extra", s1.position, s1.direction, 0.5 * s1.coefficient)
    a = [Coil(coils[0].name, (s0, extra)), Coil(coils[1].name, (s1,)), *coils[2:]]
    b = [Coil(coils[0].name, (s0,)), Coil(coils[1].name, (extra, s1)), *coils[2:]]
    return (
        CoilSystem("mapping-a", tuple(a), workspace=system.workspace),
        CoilSystem("mapping-b", tuple(b), workspace=system.workspace),
    )


def test_systems_differing_only_in_the_source_to_coil_mapping_get_their_own_plans(system, short_hold, alpha) -> None:
    a, b = two_mappings(system)
    np.testing.assert_array_equal(a.source_positions, b.source_positions)
    np.testing.assert_array_equal(a.source_moments, b.source_moments)
    assert not np.array_equal(a.source_coil, b.source_coil)
    plan_a = plan_open_loop(a, short_hold, alpha, step=STEP)
    plan_b = plan_open_loop(b, short_hold, alpha, step=STEP)
    assert_same_plan(plan_b, uncached(b, short_hold, alpha, step=STEP))
    assert np.abs(plan_a.currents - plan_b.currents).max() > 1e-3
    # each plan holds the weight on its own system (the independent numpy force model)
    for s, plan in ((a, plan_a), (b, plan_b)):
        np.testing.assert_allclose(s.force(short_hold.start, plan.currents[0], alpha), [0, 0, W], atol=1e-9)


def test_a_repeated_default_call_is_served_from_the_cache(system, short_hold, alpha, empty_cache) -> None:
    first = plan_open_loop(system, short_hold, alpha, step=STEP)
    assert plan_open_loop(system, short_hold, alpha, step=STEP) is first
    assert len(empty_cache) == 1
    plan_open_loop(system, short_hold, alpha, step=STEP, start=first.currents[0])
    assert len(empty_cache) == 1  # explicit-start plans are not stored


def test_the_cache_never_holds_more_than_its_bound(
    system, short_hold, alpha, empty_cache, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert 1 <= planner.CACHE_SIZE <= 256
    monkeypatch.setattr(planner, "CACHE_SIZE", 2)
    weights = [50e-6, 53e-6, 56e-6, 59e-6]
    plans = []
    for w in weights:
        plans.append(plan_open_loop(system, short_hold, alpha, weight=w, step=STEP))
        assert len(empty_cache) <= 2
    assert plan_open_loop(system, short_hold, alpha, weight=weights[-1], step=STEP) is plans[-1]  # newest kept
    again = plan_open_loop(system, short_hold, alpha, weight=weights[0], step=STEP)  # oldest was dropped
    assert again is not plans[0]
    assert_same_plan(again, plans[0])
    assert len(empty_cache) == 2


def test_plans_are_read_only_so_callers_cannot_change_the_cached_plan(system, short_hold, alpha) -> None:
    plan = plan_open_loop(system, short_hold, alpha, step=STEP)
    expected = plan.currents.copy()
    for arr in (plan.times, plan.currents, plan.margins):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0.0
    np.testing.assert_array_equal(plan_open_loop(system, short_hold, alpha, step=STEP).currents, expected)


def test_a_plan_does_not_share_the_arrays_it_was_built_from() -> None:
    times, currents, margins = np.array([0.0, 1.0]), np.zeros((2, 3)), np.ones(2)
    plan = CurrentPlan(times, currents, margins)
    currents[:] = 5.0
    times[1] = 9.0
    np.testing.assert_array_equal(plan.currents, np.zeros((2, 3)))
    assert plan.times[1] == 1.0
