"""The paper's experiment, run: the cube with every strategy (docs/results.md), and the policies' observation-only contract."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from baselines import STRATEGIES, OpenLoopPolicy, PidSqpPolicy
from eddy_gym.evaluation import evaluate


@pytest.fixture(scope="module")
def five_coil_cube():
    """5 trials per condition with the always-on trial variation (seeds 0-4)."""
    out = {
        s: evaluate(PidSqpPolicy("5coil", s), "5coil", "cube", 5, 0, policy_name="pid-sqp", strategy=s, progress=False)
        for s in STRATEGIES
    }
    out["open-loop"] = evaluate(OpenLoopPolicy("5coil"), "5coil", "cube", 5, 0, policy_name="open-loop", progress=False)
    return {k: v.summary() for k, v in out.items()}


def test_every_closed_loop_strategy_tracks_below_1_mm_and_loses_nothing(five_coil_cube) -> None:
    for s in STRATEGIES:
        summary = five_coil_cube[s]
        assert summary["lost_trials"] == 0
        assert summary["rmse_mm"]["mean"] < 1.0
        assert len(summary["trials"]) == 5


def test_open_loop_is_clearly_worse(five_coil_cube) -> None:
    closed = max(five_coil_cube[s]["rmse_mm"]["mean"] for s in STRATEGIES)
    open_loop = five_coil_cube["open-loop"]
    assert open_loop["lost_trials"] < 5
    assert open_loop["rmse_mm"]["mean"] > 3 * closed


def test_min_power_cuts_power_without_losing_accuracy(five_coil_cube) -> None:
    p = {s: five_coil_cube[s]["mean_power_A2"]["mean"] for s in STRATEGIES}
    assert p["min-power"] < p["min-delta"] / 5 and p["min-power"] < p["reference"] / 5
    assert five_coil_cube["min-power"]["rmse_mm"]["mean"] < 1.5 * five_coil_cube["min-delta"]["rmse_mm"]["mean"]


def test_reference_tracking_has_no_coil_switching(five_coil_cube) -> None:
    assert all(t["switches"] == 0 for t in five_coil_cube["reference"]["trials"])


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_four_coil_runs_every_strategy(strategy: str) -> None:
    s = evaluate(
        PidSqpPolicy("4coil", strategy), "4coil", "cube", 1, 0, policy_name="pid-sqp", strategy=strategy, progress=False
    ).summary()
    assert s["lost_trials"] == 0 and s["rmse_mm"]["mean"] < 1.0


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_closed_loop_survives_domain_randomization(strategy: str) -> None:
    """Force scale 0.5-2, calibration error, weight, lag, coupling, camera noise and outliers."""
    s = evaluate(
        PidSqpPolicy("5coil", strategy),
        "5coil",
        "cube",
        3,
        1000,
        env_kwargs={"randomize": True},
        policy_name="pid-sqp",
        strategy=strategy,
        progress=False,
    ).summary()
    assert s["lost_trials"] == 0 and s["rmse_mm"]["mean"] < 1.5


def test_policy_handles_batches_row_by_row() -> None:
    policy = PidSqpPolicy("5coil", "min-power")
    single = PidSqpPolicy("5coil", "min-power")
    vec = gym.make_vec("EddySphere-5coil-v0", num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = vec.reset(seed=[3, 4])
    env = gym.make("EddySphere-5coil-v0")
    o1, _ = env.reset(seed=3)
    for k in range(40):
        a, state = policy.predict(obs, episode_start=np.array([k == 0, k == 0]))
        b, _ = single.predict(o1, episode_start=k == 0)
        np.testing.assert_allclose(a[0], b, atol=1e-6)
        assert a.shape == (2, 5) and state is None and np.all(np.abs(a) <= 1)
        obs, *_ = vec.step(a)
        o1, *_ = env.step(b)


STEPS = 40


def closed_loop(strategy: str, seed: int, weight: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Observations (STEPS, D) a fresh policy saw and the actions (STEPS, n) it took, run on the env."""
    policy = PidSqpPolicy("5coil", strategy)
    env = gym.make("EddySphere-5coil-v0")
    obs, _ = env.reset(seed=seed, options=None if weight is None else {"weight": weight})
    seen, actions = [], []
    for k in range(STEPS):
        a, _ = policy.predict(obs, None, k == 0, True)
        seen.append(obs)
        actions.append(a)
        obs, _, terminated, truncated, _ = env.step(a)
        assert not (terminated or truncated)
    env.close()
    return np.array(seen), np.array(actions)


REPLAY = """
import sys
import numpy as np
from baselines import PidSqpPolicy
data = np.load(sys.argv[1])
policy = PidSqpPolicy("5coil", sys.argv[2])
actions = [policy.predict(o, None, k == 0, True)[0] for k, o in enumerate(data["obs"])]
np.save(sys.argv[3], np.array(actions))
"""


@pytest.mark.parametrize("strategy", ["min-delta", "min-power"])
def test_policy_reads_only_the_observation(strategy: str, tmp_path: Path) -> None:
    """The same observations give the same actions whatever plant is underneath, or with no env at all."""
    obs, actions = closed_loop(strategy, seed=3)
    assert np.abs(np.diff(actions, axis=0)).max() > 1e-3  # it acted on what it saw, not a constant
    # a different plant (lighter sample, other start and noise) driven by a fresh policy that is fed the
    # recorded observations: its actions are those taken on the first plant, bit for bit
    policy = PidSqpPolicy("5coil", strategy)
    other = gym.make("EddySphere-5coil-v0")
    own, _ = other.reset(seed=11, options={"weight": 0.8 * 56e-6})
    replayed, own_obs = [], []
    for k in range(STEPS):
        a, _ = policy.predict(obs[k], None, k == 0, True)
        replayed.append(a)
        own_obs.append(own)
        own, *_ = other.step(a)
    np.testing.assert_array_equal(np.array(replayed), actions)
    assert not np.allclose(np.array(own_obs), obs)  # the plant underneath really was different
    _, own_actions = closed_loop(strategy, seed=11, weight=0.8 * 56e-6)
    assert np.abs(own_actions - actions).max() > 1e-3  # and on its own observations the policy acts differently
    # in a process where no env exists, the recorded observations give the same actions again
    np.savez(tmp_path / "obs.npz", obs=obs)
    out = tmp_path / "actions.npy"
    proc = subprocess.run(
        [sys.executable, "-c", REPLAY, str(tmp_path / "obs.npz"), strategy, str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(np.load(out), actions)


def test_policy_errors() -> None:
    with pytest.raises(
        ValueError, match=r"unknown strategy 'fast'; choose one of \['min-delta', 'min-power', 'reference'\]"
    ):
        PidSqpPolicy("5coil", "fast")
    with pytest.raises(ValueError, match="plans ahead"):
        PidSqpPolicy("5coil", "reference", trajectory="random")
    with pytest.raises(ValueError, match="observation must have 23 entries"):
        PidSqpPolicy("5coil").predict(np.zeros(10))
