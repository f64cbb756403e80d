"""The force-oracle bound (benchmarks.bench_force_oracle): its zero residual is the strongest classical
controller itself, and feeding back the true force error tracks better than that controller."""

from __future__ import annotations

import numpy as np

from baselines import PidSqpPolicy
from benchmarks.bench_force_oracle import run
from eddy_gym.evaluation import evaluate


def test_the_zero_oracle_is_the_tuned_force_scale_min_power_loop_trial_for_trial() -> None:
    seeds = [5000, 5001]
    rmse, lost = run(0.0, "wide", seeds, trajectory="hold")
    policy = PidSqpPolicy("5coil", "min-power", trajectory="hold", observer="force-scale", tuning="tuned")
    ev = evaluate(policy, trajectory="hold", trials=2, seed=5000, env_kwargs={"randomize": "wide"}, progress=False)
    assert not lost.any()
    np.testing.assert_array_equal(rmse, [t.rmse_mm for t in ev.trials])


def test_feeding_back_the_true_force_error_tracks_better_than_the_controller_alone() -> None:
    """On the wide cube (it gained on 90 of 100 validation cubes; on the short hold it need not)."""
    seeds = [5000, 5001, 5002, 5003]
    base, base_lost = run(0.0, "wide", seeds)
    oracle, oracle_lost = run(1.0, "wide", seeds)
    assert not base_lost.any() and not oracle_lost.any()
    assert np.all(oracle < base), (oracle, base)
    assert np.mean(oracle) < 0.9 * np.mean(base)
