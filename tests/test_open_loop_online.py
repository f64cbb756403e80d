"""The open-loop policy replanning online: islands found as the reference comes, none planned ahead."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import OpenLoopPolicy
from eddy_gym.evaluation import evaluate

SHORT_RANDOM = {"trajectory_kwargs": {"duration": 20.0}}


def test_online_replanning_holds_the_cube_at_least_as_well_as_the_plan() -> None:
    plan = evaluate(OpenLoopPolicy("5coil", "cube"), "5coil", "cube", 1, 0, progress=False).trials[0]
    online_policy = OpenLoopPolicy("5coil", "cube", replan="online")
    online = evaluate(online_policy, "5coil", "cube", 1, 0, progress=False).trials[0]
    assert not plan.lost and not online.lost
    # the paper's typical open-loop trial: 2.3 mm; each online island is the stiffest locally, so the
    # weight error's offset is no larger than along the plan's 5 mN/m continuation
    assert online.rmse_mm < 2.3
    assert online.rmse_mm < 1.1 * plan.rmse_mm
    replans = online_policy.controller.replan_seconds
    assert abs(len(replans) - 109.0 / 0.2) <= 2  # one per period over the 109 s cube


def test_online_replanning_follows_a_path_no_one_planned() -> None:
    with pytest.raises(ValueError, match="replan='online'"):
        OpenLoopPolicy("5coil", "random")
    policy = OpenLoopPolicy("5coil", "random", replan="online")
    res = evaluate(policy, "5coil", "random", 2, 5000, progress=False, env_kwargs=SHORT_RANDOM, batch_size=2)
    singles = [
        evaluate(
            OpenLoopPolicy("5coil", None, replan="online"),
            "5coil",
            "random",
            1,
            seed,
            progress=False,
            env_kwargs=SHORT_RANDOM,
        ).trials[0]
        for seed in (5000, 5001)
    ]
    assert not any(t.lost for t in res.trials)
    assert all(t.rmse_mm < 2.3 for t in res.trials)
    # a row's currents depend on its own observations: each row of the batch equals its trial alone
    for row, single in zip(res.trials, singles):
        assert row.rmse_mm == single.rmse_mm and row.mean_power_A2 == single.mean_power_A2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"replan": "sometimes"}, r"unknown replan mode 'sometimes'; choose one of \['plan', 'online'\]"),
        ({"replan": "online", "replan_period": 0.0}, "replan_period must be a finite number of seconds > 0, got 0.0"),
        ({"replan": "online", "replan_period": float("nan")}, "replan_period must be"),
    ],
)
def test_bad_replan_settings_are_refused(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        OpenLoopPolicy("5coil", "cube", **kwargs)


def test_the_online_controller_ramps_to_the_island_ahead() -> None:
    policy = OpenLoopPolicy("5coil", "hold", replan="online", replan_period=0.5)
    centre = policy.layout.centre
    # a reference at the centre, moving at 2 mm/s in x: the island is searched 1 mm ahead
    ctrl = policy._new_controller()
    d0 = {"time": 0.0, "ref_pos": centre.copy(), "ref_vel": np.zeros(3)}
    ctrl.reset(d0)
    i0 = ctrl.act(d0)
    d1 = {"time": 0.5, "ref_pos": centre.copy(), "ref_vel": np.array([2e-3, 0, 0])}
    i1_start = ctrl.act(d1)
    np.testing.assert_allclose(i1_start, i0)  # the ramp starts where the currents are
    ahead = centre + np.array([1e-3, 0, 0])
    system = policy.system
    np.testing.assert_allclose(system.force(ahead, ctrl.target, policy.model.alpha), [0, 0, policy.weight], atol=1e-12)
    mid = ctrl.act({"time": 0.75, "ref_pos": centre, "ref_vel": np.array([2e-3, 0, 0])})
    np.testing.assert_allclose(mid, 0.5 * (i0 + ctrl.target))  # halfway through the period, halfway there
    assert len(ctrl.replan_seconds) == 2


def test_the_cli_names_the_online_policy() -> None:
    from eddy_cli.policies import resolve_policy
    from eddy_cli.policy_spec import parse_policy_spec

    policy = resolve_policy("open-loop-online", "5coil", "min-delta", "random")
    assert isinstance(policy, OpenLoopPolicy) and policy.replan == "online" and policy.plan is None
    spec = parse_policy_spec("open-loop-online")
    assert spec.slug == "open-loop-online" and spec.choice.name == "open-loop-online"
    with pytest.raises(ValueError, match="applies to the pid-sqp policy only"):
        parse_policy_spec("open-loop-online:observer=force-scale")


def _episode(ctrl, start_x: float, steps: int = 40) -> np.ndarray:
    """Currents (A) over ``steps`` 30 Hz updates of a reference moving at 1 mm/s in y from x = ``start_x``."""
    centre = np.array([0.0, 0.0, 0.025])
    out = []
    for k in range(steps):
        t = k / 30.0
        d = {"time": t, "ref_pos": centre + np.array([start_x, 1e-3 * t, 0.0]), "ref_vel": np.array([0.0, 1e-3, 0.0])}
        if k == 0:
            ctrl.reset(d)
        out.append(ctrl.act(d).copy())
    return np.array(out)


def test_an_episode_keeps_nothing_of_the_last_one() -> None:
    policy = OpenLoopPolicy("5coil", "hold", replan="online")
    used = policy._new_controller()
    _episode(used, 2e-3)
    second = _episode(used, -1e-3)
    fresh = _episode(policy._new_controller(), -1e-3)
    np.testing.assert_array_equal(second, fresh)
    assert len(used.replan_seconds) == 7  # this episode's replans only: at 0, 0.2, ... 1.2 s
    # an episode that starts where no island holds its force plays zero currents, not the last ramp
    used.force = np.array([0.0, 0.0, -5e-3])
    np.testing.assert_array_equal(_episode(used, 0.0, steps=3), np.zeros((3, 5)))
