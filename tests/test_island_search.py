"""The warm island search (continuation from the last islands), checked against cold searches; the plain call is cold."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from baselines import IslandSearch, PidSqpPolicy, stable_islands
from baselines.islands import WARM_RADIUS_M

W = 56e-6
ROUNDING_A = 1e-4 + 1e-9  # one unit of the islands' rounding: the same optimum, rounded on either side


def same_islands(a, b) -> bool:
    return len(a) == len(b) and all(
        np.abs(x.currents - y.currents).max() <= ROUNDING_A and abs(x.margin - y.margin) < 1e-9 for x, y in zip(a, b)
    )


@pytest.fixture(scope="module")
def five():
    s = eddy_gym.load_system("5coil")
    return s, PidSqpPolicy(s).model.alpha


def test_a_warm_search_a_few_mm_on_finds_the_cold_searchs_islands(five) -> None:
    s, alpha = five
    search = IslandSearch(s, alpha)
    p = s.workspace_center.copy()
    first = search(p, [0, 0, W])
    assert not search.last_was_warm
    assert same_islands(first, stable_islands(s, p, [0, 0, W], alpha, warm=False))
    for step in ([2e-3, 0, 0], [0, -2e-3, 1e-3], [1.5e-3, 1.5e-3, 1.5e-3]):
        p = p + np.array(step)
        warm = search(p, [0, 0, W])
        assert search.last_was_warm
        cold = stable_islands(s, p, [0, 0, W], alpha, warm=False)
        assert len(cold) >= 8
        assert same_islands(warm, cold)
        # each is an island of this point, not the last one's: the force is held here
        for isl in warm:
            np.testing.assert_allclose(s.force(p, isl.currents, alpha), [0, 0, W], atol=1e-12)


def test_a_far_point_another_force_or_a_forgotten_search_is_cold_and_bit_identical(five) -> None:
    s, alpha = five
    c = s.workspace_center
    search = IslandSearch(s, alpha, n_starts=16)
    search(c, [0, 0, W])
    far = c + np.array([WARM_RADIUS_M * 1.2, 0, 0])
    cases = [(far, [0, 0, W]), (far, [0, 0, 1.1 * W])]
    for p, f in cases:
        got = search(p, f)
        assert not search.last_was_warm
        want = stable_islands(s, p, f, alpha, n_starts=16, warm=False)
        assert [i.currents.tobytes() for i in got] == [i.currents.tobytes() for i in want]
    search.forget()
    search(far, [0, 0, 1.1 * W])
    assert not search.last_was_warm


def test_the_plain_call_is_a_cold_search_that_touches_no_memory(five) -> None:
    from baselines import islands as module

    s, alpha = five
    module._MEMORY.clear()
    p = s.workspace_center
    first = stable_islands(s, p, [0, 0, W], alpha, n_starts=16)
    assert not module._MEMORY and first
    stable_islands(s, p, [0, 0, W], alpha, n_starts=16, warm=True)  # a memory at p, for these settings
    remembered = next(iter(module._MEMORY.values()))._last
    moved = p + np.array([2e-3, 0, 0])
    got = stable_islands(s, moved, [0, 0, W], alpha, n_starts=16)
    fresh = IslandSearch(s, alpha, n_starts=16)(moved, [0, 0, W])  # a search with no history
    assert [i.currents.tobytes() for i in got] == [i.currents.tobytes() for i in fresh]
    assert next(iter(module._MEMORY.values()))._last is remembered  # neither read nor written
    warm = IslandSearch(s, alpha, n_starts=16)
    warm(p, [0, 0, W])
    warm(moved, [0, 0, W])
    assert warm.last_was_warm  # what the plain call would have done before: a warm search from p


def test_warm_calls_remember_per_system_and_a_cold_call_touches_no_memory(five) -> None:
    from baselines import islands as module

    s, alpha = five
    four = eddy_gym.load_system("4coil")
    alpha4 = PidSqpPolicy(four).model.alpha
    module._MEMORY.clear()
    p = s.workspace_center
    stable_islands(s, p, [0, 0, W], alpha, n_starts=16, warm=True)
    stable_islands(four, four.workspace_center, [0, 0, W], alpha4, n_starts=16, warm=True)
    assert len(module._MEMORY) == 2  # one search per system
    five_search = next(v for v in module._MEMORY.values() if v.system.n_coils == 5)
    stable_islands(s, p + np.array([1e-3, 0, 0]), [0, 0, W], alpha, n_starts=16, warm=True)
    assert five_search.last_was_warm  # the 4-coil call in between did not disturb it
    before = dict(module._MEMORY)
    last = five_search._last
    stable_islands(s, p + np.array([2e-3, 0, 0]), [0, 0, W], alpha, n_starts=16)
    assert dict(module._MEMORY) == before and five_search._last is last
    # other settings are another search: no warm start from islands found with 16 starts
    stable_islands(s, p, [0, 0, W], alpha, n_starts=32, warm=True)
    assert len(module._MEMORY) == 3


def test_a_warm_search_whose_islands_all_vanished_looks_everywhere(five) -> None:
    from baselines.islands import Island

    s, alpha = five
    search = IslandSearch(s, alpha, n_starts=16, warm_starts=0)
    c = s.workspace_center
    want = search(c, [0, 0, W])
    # remembered: one "island" at zero currents, from which the SQP cannot start (no force gradient)
    gone = Island(currents=np.zeros(5), stiffness=np.zeros(3), margin=1.0, residual=0.0)
    search._last = (c.copy(), np.array([0.0, 0.0, W]), [gone])
    got = search(c + np.array([1e-3, 0, 0]), [0, 0, W])
    assert not search.last_was_warm and got
    cold = stable_islands(s, c + np.array([1e-3, 0, 0]), [0, 0, W], alpha, n_starts=16, warm=False)
    assert [i.currents.tobytes() for i in got] == [i.currents.tobytes() for i in cold]
    assert want  # the search that was remembered over had islands


def test_no_island_anywhere_gives_an_empty_list_warm_or_cold(five) -> None:
    s, alpha = five
    search = IslandSearch(s, alpha, n_starts=8)
    # a downward magnetic force on a diamagnetic sphere: no island anywhere
    assert search(s.workspace_center, [0, 0, -5e-3]) == []
    assert search(s.workspace_center + 1e-3, [0, 0, -5e-3]) == []
    assert not search.last_was_warm  # nothing remembered to start from


def test_remembered_islands_cannot_be_changed_by_a_caller(five) -> None:
    s, alpha = five
    islands = stable_islands(s, s.workspace_center, [0, 0, W], alpha, n_starts=8, warm=True)
    with pytest.raises(ValueError, match="read-only"):
        islands[0].currents[0] = 0.0
