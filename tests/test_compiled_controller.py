"""The compiled batched PID + SQP controller and its per-row path (the same kernels, a batch of one) act alike to the bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from baselines import PidSqpPolicy
from eddy_gym.sensing.cameras import CameraNoise


@pytest.mark.parametrize(
    ("strategy", "start"),
    [("min-delta", "island"), ("min-power", "island"), ("reference", "island"), ("min-delta", "zero")],
)
def test_compiled_and_per_row_controllers_act_alike(strategy: str, start: str) -> None:
    n = 3
    vec = gym.make_vec(
        "EddySphere-5coil-v0", num_envs=n, vectorization_mode="vector_entry_point", trajectory="hold",
        trajectory_kwargs={"duration": 14.0}, randomize=True, camera_noise=CameraNoise(outlier=0.03, dropout=0.05),
    )  # fmt: skip
    fast = PidSqpPolicy("5coil", strategy, trajectory="hold", start=start)
    slow = PidSqpPolicy("5coil", strategy, trajectory="hold", compiled=False, start=start)
    assert fast.compiled and not slow.compiled
    obs, _ = vec.reset(seed=20)
    starts = np.ones(n, bool)
    for k in range(300):
        if k == 150:
            fast.reset(np.array([False, True, False]))  # a restart mid-run, one row only
            slow.reset(np.array([False, True, False]))
        a, _ = fast.predict(obs, episode_start=starts)
        b, _ = slow.predict(obs, episode_start=starts)
        np.testing.assert_array_equal(a, b, err_msg=f"update {k}")  # the same kernels: the same bits
        np.testing.assert_array_equal(fast.position_estimate(), slow.position_estimate())
        starts[:] = False
        obs, _, terminated, truncated, _ = vec.step(a)
        assert not terminated.any()
    np.testing.assert_array_equal(fast.rejected_measurements(), slow.rejected_measurements())
    assert fast.rejected_measurements().sum() > 0  # the outlier gate was exercised


def test_the_compiled_controller_handles_a_single_observation() -> None:
    env = gym.make("EddySphere-5coil-v0")
    obs, _ = env.reset(seed=0)
    fast, slow = PidSqpPolicy("5coil"), PidSqpPolicy("5coil", compiled=False)
    for k in range(20):
        a, _ = fast.predict(obs, episode_start=k == 0)
        b, _ = slow.predict(obs, episode_start=k == 0)
        assert a.shape == (5,) and a.dtype == np.float32
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)


@pytest.mark.parametrize("compiled", [True, False])
def test_request_then_allocate_is_predict_and_the_extra_force_is_allocated(compiled: bool) -> None:
    n = 2
    vec = gym.make_vec(
        "EddySphere-5coil-v0", num_envs=n, vectorization_mode="vector_entry_point", trajectory="hold",
        trajectory_kwargs={"duration": 14.0}, randomize=True,
    )  # fmt: skip
    whole = PidSqpPolicy("5coil", "min-delta", trajectory="hold", compiled=compiled)
    halves = PidSqpPolicy("5coil", "min-delta", trajectory="hold", compiled=compiled)
    obs, _ = vec.reset(seed=3)
    start = np.ones(n, bool)
    for k in range(60):
        a, _ = whole.predict(obs, episode_start=start)
        request = halves.request(obs, episode_start=start)
        np.testing.assert_array_equal(request, whole.desired_force())
        b = halves.allocate(np.zeros((n, 3)))
        np.testing.assert_array_equal(a, b, err_msg=f"update {k}")
        start[:] = False
        obs, *_ = vec.step(a)
    with pytest.raises(RuntimeError, match="request"):
        halves.allocate(np.zeros((n, 3)))
    # an extra force is allocated on top of the request: the currents produce request + extra
    request = halves.request(obs)
    extra = np.array([[2e-5, 0.0, -1e-5], [0.0, 0.0, 0.0]])
    actions = halves.allocate(extra)
    at = halves.position_estimate()
    for k in range(n):
        currents = actions[k].astype(float) * halves.system.current_limit  # float32 actions: ~1e-7 relative
        f = halves.allocator.force(at[k], currents)
        np.testing.assert_allclose(f, request[k] + extra[k], atol=1e-8)


def test_the_compiled_allocator_alone_matches_the_force_allocator() -> None:
    from baselines import ForceAllocator
    from baselines.nominal import NominalModel

    policy = PidSqpPolicy("5coil", trajectory="hold")
    model = NominalModel.paper(policy.system)
    allocator = ForceAllocator(policy.system, model.alpha)
    rng = np.random.default_rng(4)
    positions = np.array([0.0, 0.0, 0.025]) + rng.uniform(-3e-3, 3e-3, (4, 3))
    forces = model.hover_force + rng.uniform(-3e-5, 3e-5, (4, 3))
    start = np.tile(policy.initial_currents(np.array([0.0, 0.0, 0.025])), (4, 1))
    currents = start.copy()
    ok = policy.allocate_at(positions, forces, currents)
    for k in range(4):
        expected = allocator.solve(positions[k], forces[k], reference=start[k], initial=start[k])
        assert ok[k] == expected.success
        np.testing.assert_allclose(currents[k], expected.currents, rtol=1e-9, atol=1e-9)


def test_out_of_reach_from_zero_currents_the_best_effort_starts_from_the_best_restart() -> None:
    """Zero currents have no linearisation (the force is quadratic in I): a best effort from there
    would stay at zero. Both allocators then start it from their best restart instead."""
    from baselines import ForceAllocator
    from baselines.nominal import NominalModel

    policy = PidSqpPolicy("5coil", trajectory="hold", start="zero")
    model = NominalModel.paper(policy.system)
    allocator = ForceAllocator(policy.system, model.alpha)
    here = np.array([0.0, 0.0, 0.025])
    far = model.hover_force + np.array([5e-3, 0.0, 0.0])  # 5 mN sideways: far out of reach
    res = allocator.solve(here, far, reference=np.zeros(5), initial=np.zeros(5))
    assert not res.success and np.max(np.abs(res.currents)) > 1.0
    assert res.residual < 0.99 * np.linalg.norm(far)  # closer than zero currents' |F_d|
    currents = np.zeros((1, 5))
    ok = policy.allocate_at(here[None], far[None], currents)
    assert not ok[0]
    np.testing.assert_allclose(currents[0], res.currents, rtol=1e-9, atol=1e-9)


def test_the_start_currents_option() -> None:
    here = np.array([0.0, 0.0, 0.025])
    island = PidSqpPolicy("5coil", trajectory="hold").initial_currents(here)
    zero = PidSqpPolicy("5coil", trajectory="hold", start="zero")
    np.testing.assert_array_equal(zero.initial_currents(here), np.zeros(5))
    assert np.sum(island**2) > 1e4  # the stiffest island sits near the current limits (A^2)
    # from zero, the first allocation finds a hover solution of far less power
    env = gym.make("EddySphere-5coil-v0", trajectory="hold")
    obs, _ = env.reset(seed=3)
    a, _ = zero.predict(obs, episode_start=True)
    first = a.astype(float) * env.unwrapped.system.current_limit
    assert 0 < np.sum(first**2) < 0.5 * np.sum(island**2)
    with pytest.raises(ValueError, match=r"unknown start 'stiff'; choose one of \['island', 'zero'\]"):
        PidSqpPolicy("5coil", start="stiff")
    with pytest.raises(ValueError, match="the 'reference' strategy starts from its plan"):
        PidSqpPolicy("5coil", "reference", start="zero")


@pytest.mark.parametrize(("n_states", "scaled"), [(6, False), (7, True)])
def test_each_rows_type_compiles_only_its_own_observer(n_states: int, scaled: bool) -> None:
    """The filter kernel picks the observer from the row record's type when compiled (7 states: the
    force-scale filter): the kernel for the paper's rows holds no force-scale filter, and the
    force-scale rows' kernel holds no call into the paper's prediction."""
    import re

    import numba

    from baselines import compiled_controller as cc
    from baselines.first_compile import request_args, signature

    record = numba.typeof(np.zeros(1, cc.row_dtype(5, 1, n_states))[0])
    assert cc._scaled(record) is scaled
    observer = "force-scale" if scaled else "paper"
    rows = PidSqpPolicy("5coil", "min-delta", observer=observer, start="zero").controller_rows
    sig = signature(request_args(rows))
    cc.request_rows.compile(sig)
    linked = str(cc.request_rows.overloads[sig].library._get_module_for_linking())
    # numba's mangled names: baselines.scale_ekf.predict_scaled, baselines.ekf._predict
    assert bool(re.search(r"define [^\n]*scale_ekf\d+predict_scaled", linked)) is scaled
    assert bool(re.search(r"define [^\n]*\d+ekf\d+_predict(?!_)", linked)) is not scaled
