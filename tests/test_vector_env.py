"""The batched vector env: same physics as the single env, Gymnasium's vector API, autoreset modes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import eddy_gym
from eddy_gym.envs.simulation import PARALLEL_MIN_TRIALS


def make_vec(n: int, **kwargs) -> gym.vector.VectorEnv:
    return gym.make_vec("EddySphere-5coil-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def test_make_vec_uses_the_batched_env_and_accepts_max_episode_steps() -> None:
    env = make_vec(4, max_episode_steps=7)
    assert isinstance(env.unwrapped, eddy_gym.EddySphereVectorEnv)
    assert env.observation_space.shape == (4, 23) and env.action_space.shape == (4, 5)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    env.reset(seed=0, options={"start": [0, 0, 0.03]})
    for _k in range(7):
        _, _, terminated, truncated, _ = env.step(np.zeros((4, 5), np.float32))
    assert truncated.all() and not terminated.any()


@pytest.mark.parametrize(("randomize", "n"), [(False, 3), (True, 3), (True, PARALLEL_MIN_TRIALS)])
def test_batched_and_single_envs_give_identical_trajectories(randomize: bool, n: int) -> None:
    """Same seeds and actions: the same observations, rewards and true states, through an autoreset
    (at PARALLEL_MIN_TRIALS trials the batch runs on numba's threads; trials 0, 1 and the last checked)."""
    steps = 160
    seeds = list(range(10, 10 + n))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, (steps, n, 5)).astype(np.float32)
    actions[:, 1] = 0.0  # trial 1 sinks, is lost and autoresets mid-run
    vec = make_vec(n, randomize=randomize)
    obs_v, _ = vec.reset(seed=seeds)
    v_obs, v_rew, v_pos = [obs_v], [], []
    for k in range(steps):
        o, r, te, tr, info = vec.step(actions[k])
        v_obs.append(o)
        v_rew.append(r)
        v_pos.append(info["position"])
    v_obs, v_rew, v_pos = np.array(v_obs), np.array(v_rew), np.array(v_pos)
    resets = 0
    for i in (0, 1, n - 1):
        seed = seeds[i]
        env = gym.make("EddySphere-5coil-v0", randomize=randomize)
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs, v_obs[0, i])
        done = False
        for k in range(steps):
            if done:  # NEXT_STEP autoreset: this step's action is ignored and the trial resets
                obs, info = env.reset()
                r, done = 0.0, False
                resets += 1
            else:
                obs, r, te, tr, info = env.step(actions[k, i])
                done = te or tr
            np.testing.assert_array_equal(obs, v_obs[k + 1, i], err_msg=f"trial {i} step {k}")
            assert r == v_rew[k, i]
            np.testing.assert_array_equal(info["position"], v_pos[k, i])
    assert resets >= 1


def test_same_step_autoreset_reports_the_final_observation() -> None:
    vec = make_vec(2, autoreset_mode="SameStep")
    vec.reset(seed=0)
    for _ in range(300):
        obs, _, terminated, _, info = vec.step(np.zeros((2, 5), np.float32))
        if terminated.any():
            break
    assert terminated.any()
    i = int(np.argmax(terminated))
    final = eddy_gym.envs.EddySphereEnv().layout.decode(info["final_obs"][i])
    assert final["meas_pos"][2] < 0.015  # the final observation sees it near the floor
    assert info["final_info"]["lost"][i]
    restarted = vec.unwrapped.layout.decode(obs[i])
    assert abs(restarted["meas_pos"][2] - 0.025) < 0.004  # the returned obs is already the new episode


def test_disabled_autoreset_needs_a_reset_mask() -> None:
    vec = make_vec(2, autoreset_mode=AutoresetMode.DISABLED)
    vec.reset(seed=0)
    for _ in range(300):
        _, _, terminated, _, _ = vec.step(np.zeros((2, 5), np.float32))
        if terminated.all():
            break
    before = vec.unwrapped.sim.pos.copy()
    vec.reset(options={"reset_mask": np.array([True, False])})
    sim = vec.unwrapped.sim
    assert sim.k[0] == 0 and sim.k[1] > 0
    np.testing.assert_array_equal(sim.pos[1], before[1])


def test_bad_vector_arguments() -> None:
    with pytest.raises(ValueError, match="unknown autoreset_mode 'Sometimes'"):
        make_vec(2, autoreset_mode="Sometimes")
    vec = make_vec(2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 5\)"):
        vec.step(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="seed list must have 2 entries"):
        vec.reset(seed=[1, 2, 3])


def test_without_autoreset_a_finished_trial_is_held_as_it_ended() -> None:
    vec = make_vec(2, autoreset_mode=AutoresetMode.DISABLED)
    vec.reset(seed=0)
    actions = np.zeros((2, 5), np.float32)
    for _ in range(300):
        _, _, terminated, _, _ = vec.step(actions)
        if terminated.any():
            break
    i = int(np.argmax(terminated))
    sim = vec.unwrapped.sim
    k, pos = sim.k[i], sim.pos[i].copy()
    _, reward, terminated, truncated, _ = vec.step(actions)
    assert sim.k[i] == k and np.array_equal(sim.pos[i], pos)  # not stepped again
    assert reward[i] == 0.0 and not terminated[i] and not truncated[i]  # no repeated loss penalty
    vec.reset(options={"reset_mask": np.eye(2, dtype=bool)[i]})
    vec.step(actions)
    assert sim.k[i] == 1


def test_hostile_trajectory_and_latency_arguments_are_refused() -> None:
    from eddy_gym.sensing.cameras import CameraNoise

    for kwargs, message in [
        ({"trajectory": "hold", "trajectory_kwargs": {"duration": float("nan")}}, "must be finite"),
        ({"trajectory": "hold", "trajectory_kwargs": {"duration": 1e9}}, r"duration must be in \(0, 3600\] s"),
        ({"trajectory": "hold", "trajectory_kwargs": {"speed": 2.0}}, "does not take trajectory_kwargs"),
    ]:
        with pytest.raises(ValueError, match=message):
            make_vec(2, **kwargs)
    with pytest.raises(ValueError, match=r"latency_frames must be in \[0, 100\]"):
        CameraNoise(latency_frames=10**7)


def test_a_threaded_batch_leaves_torch_on_the_threads_it_was_set_to() -> None:
    """Starting numba's OpenMP pool (the first threaded step) would set torch's thread count too; a
    fresh process, as a training script is, checks that it stays at 1."""
    import subprocess
    import sys

    import numba

    pytest.importorskip("torch")
    code = (
        "import numpy as np, torch, numba\n"
        "torch.set_num_threads(1)\n"
        "from eddy_gym.envs.simulation import EddySimulation, PARALLEL_MIN_TRIALS\n"
        "sim = EddySimulation('5coil', n_envs=PARALLEL_MIN_TRIALS)\n"
        "rngs = [np.random.default_rng(k) for k in range(sim.n)]\n"
        "sim.reset(np.ones(sim.n, bool), rngs)\n"
        "sim.step(np.zeros((sim.n, 5)), rngs)\n"
        "print(torch.get_num_threads(), numba.get_num_threads())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True).stdout
    torch_threads, numba_threads = (int(v) for v in out.split())
    assert torch_threads == 1
    assert numba_threads == numba.config.NUMBA_NUM_THREADS  # while the step itself used all of numba's
