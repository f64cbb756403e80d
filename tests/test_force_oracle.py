"""The force-oracle bound (benchmarks.bench_force_oracle): its zero residual is the strongest classical
controller itself, and feeding back the true force error tracks better than that controller."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from baselines import PidSqpPolicy
from benchmarks.bench_force_oracle import AUTHORITY, ForceOracle, run
from eddy_gym.evaluation import evaluate


def test_the_oracle_accumulates_the_force_deficit_clips_it_and_starts_rows_at_zero() -> None:
    """r_t = r_(t-1) + F_req,(t-1) - F_true,t per axis, at most AUTHORITY, zero on a row's first update."""
    requests = [np.array([[10e-6, 0.0, 50e-6], [0.0, 0.0, 0.0]])]
    oracle = ForceOracle(1.0)
    oracle.policy = SimpleNamespace(level=SimpleNamespace(baseline=SimpleNamespace(desired_force=lambda: requests[0])))
    oracle.sim = SimpleNamespace(force=np.zeros((2, 3)))
    obs = np.zeros((2, 4), np.float32)
    a0 = oracle(obs, np.array([True, True]))
    assert np.all(a0 == 0.0)
    oracle.sim.force = np.array([[8e-6, 1e-6, 45e-6], [0.0, 0.0, 0.0]])  # 2 uN short in x, 1 uN over in y, 5 short in z
    a1 = oracle(obs, np.array([False, False]))
    np.testing.assert_allclose(a1[0] * AUTHORITY, [2e-6, -1e-6, 5e-6], atol=1e-12)
    oracle.sim.force = np.array([[11e-6, 0.0, 49e-6], [0.0, 0.0, 0.0]])  # with r: 1 uN over in x, 6 short in z
    a2 = oracle(obs, np.array([False, False]))
    np.testing.assert_allclose(a2[0] * AUTHORITY, [1e-6, -1e-6, 6e-6], atol=1e-12)  # accumulated, not replaced
    oracle.sim.force = np.array([[11e-6, 0.0, -200e-6], [0.0, 0.0, 0.0]])
    a3 = oracle(obs, np.array([False, True]))
    assert a3[0, 2] == 1.0 and np.all(a3[1] == 0.0)  # clipped at AUTHORITY; a restarting row acts not at all
    zero = ForceOracle(0.0)
    zero.policy, zero.sim = oracle.policy, oracle.sim
    zero(obs, np.array([True, True]))
    assert np.all(zero(obs, np.array([False, False])) == 0.0)


def test_the_zero_oracle_is_the_tuned_force_scale_min_power_loop_trial_for_trial() -> None:
    seeds = [5000, 5001]
    rmse, lost = run(0.0, "wide", seeds, trajectory="hold")
    policy = PidSqpPolicy("5coil", "min-power", trajectory="hold", observer="force-scale", tuning="tuned")
    ev = evaluate(policy, trajectory="hold", trials=2, seed=5000, env_kwargs={"randomize": "wide"}, progress=False)
    assert not lost.any()
    np.testing.assert_array_equal(rmse, [t.rmse_mm for t in ev.trials])


def test_feeding_back_the_true_force_error_tracks_better_than_the_controller_alone() -> None:
    """On the wide cube (it gains on about 9 of 10 validation cubes; on the short hold it need not)."""
    seeds = [5000, 5001, 5002, 5003]
    base, base_lost = run(0.0, "wide", seeds)
    oracle, oracle_lost = run(1.0, "wide", seeds)
    assert not base_lost.any() and not oracle_lost.any()
    # one trial can go either way (the feedback amplifies 1e-11 N differences), the mean cannot
    assert np.count_nonzero(oracle < base) >= 3 and np.mean(oracle) < 0.9 * np.mean(base), (oracle, base)
