"""The envs on RLlib (``eddy_gym.rllib``): registration and one PPO iteration.

RLlib 2.60 pins gymnasium 1.2.2, so these run in a venv of their own (``pip install -e ".[rllib,test]"``;
CI does this); where RLlib is not installed they are skipped.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="RLlib is in the 'rllib' extra (its own venv)")

import ray  # noqa: E402

import eddy_gym.rllib  # noqa: E402
from eddy_gym.envs.vector import EddySphereVectorEnv  # noqa: E402

ENV_CONFIG = {"trajectory": "random", "trajectory_kwargs": {"duration": 10.0}}


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _creator(env_id):
    from ray.tune.registry import ENV_CREATOR, _global_registry

    return _global_registry.get(ENV_CREATOR, env_id)


def test_register_adds_both_ids_single_and_batched(local_ray):
    from ray.rllib.env.env_context import EnvContext

    ids = eddy_gym.rllib.register()
    assert ids == ("EddySphere-5coil-v0", "EddySphere-4coil-v0")
    for env_id, n_coils in (("EddySphere-5coil-v0", 5), ("EddySphere-4coil-v0", 4)):
        single = _creator(env_id)(EnvContext(dict(ENV_CONFIG), worker_index=1))
        assert single.action_space.shape == (n_coils,)
        batched = _creator(env_id)(EnvContext({**ENV_CONFIG, "num_envs": 3}, worker_index=1))
        assert isinstance(batched.unwrapped, EddySphereVectorEnv) and batched.num_envs == 3
        # trial i of the batched env seeded s is the single env seeded s + i (Gymnasium's rule)
        obs_b, _ = batched.reset(seed=7)
        obs_s, _ = single.reset(seed=8)
        np.testing.assert_array_equal(obs_b[1], obs_s)
        single.close()
        batched.close()


def test_unknown_env_id_is_one_line_error():
    with pytest.raises(ValueError, match=r"unknown env id 'EddySphere-3coil-v0'; choose one of"):
        eddy_gym.rllib.make_env("EddySphere-3coil-v0", {})


def test_one_ppo_iteration_on_the_batched_env(local_ray):
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig

    eddy_gym.rllib.register()
    config = (
        PPOConfig()
        .environment("EddySphere-5coil-v0", env_config=ENV_CONFIG)
        .env_runners(
            num_env_runners=0,
            num_envs_per_env_runner=8,
            gym_env_vectorize_mode="vector_entry_point",
            rollout_fragment_length=64,
        )  # fmt: skip
        .training(train_batch_size_per_learner=512, minibatch_size=128, num_epochs=1, lr=1e-3)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        assert isinstance(algo.env_runner.env.unwrapped, EddySphereVectorEnv)
        before = {k: v.clone() for k, v in algo.get_module().state_dict().items()}
        result = algo.train()
        after = algo.get_module().state_dict()
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 512
        changed = [k for k in before if not torch.equal(before[k], torch.as_tensor(after[k]))]
        assert changed, "one PPO iteration left every weight as it was"
        learner = result["learners"]["default_policy"]
        assert np.isfinite(learner["total_loss"])
    finally:
        algo.stop()
