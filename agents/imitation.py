"""Imitation warm start: fit a PPO agent to the baseline controller before reinforcement learning.

The teacher is the action level's own baseline (:meth:`agents.action_levels.ActionLevel.teacher_actions`):
at the ``force`` level, the paper's EKF + PID force request. The training env is driven by the
teacher's action plus Gaussian noise, so that the data also hold the states a student's own
errors lead to, and every step is labelled with the teacher's noise-free action. Then, by
minibatch Adam on the normalised observations:

* the actor's mean is fitted to the labels (least squares; the log std stays as configured);
* the critic is fitted to the discounted, normalised rewards-to-go of the same rollouts, so
  that PPO's first advantages are not those of a random critic (which would push a good actor
  anywhere in its first updates).

The rollouts update the env's normalisation statistics, as training would. They draw their
trials from the run's training seeds (never from evaluation seeds).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ImitationResult", "imitate"]

RETURN_TAIL = 200
"""Steps at the end of each env's rollout left out of the critic's targets (their returns are cut short)."""


@dataclass(frozen=True)
class ImitationResult:
    """What the warm start did: samples, and the actor's mean squared error to the labels."""

    samples: int
    actor_mse_before: float
    actor_mse_after: float
    teacher_episodes_lost: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "actor_mse_before": self.actor_mse_before,
            "actor_mse_after": self.actor_mse_after,
            "teacher_episodes_lost": self.teacher_episodes_lost,
        }


def imitate(
    model: Any,
    env: Any,
    level: Any,
    steps: int,
    rng: np.random.Generator,
    noise: float = 0.05,
    epochs: int = 60,
    batch_size: int = 1024,
    learning_rate: float = 1e-3,
    gamma: float = 0.99,
) -> ImitationResult:
    """Collect ``steps`` env steps (over all envs) under the noisy teacher and fit ``model``'s policy.

    :param model: an SB3 PPO model (an ``ActorCriticPolicy``)
    :param env: its training env (a ``VecEnv``, possibly ``VecNormalize``-wrapped)
    :param level: the env's :class:`~agents.action_levels.ActionLevel`
    :param noise: std of the Gaussian noise on the teacher's action (action units)
    """
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.vec_env import VecNormalize

    if not isinstance(model.policy, ActorCriticPolicy) or getattr(model.policy, "lstm_actor", None) is not None:
        raise ValueError("the imitation warm start fits a feed-forward actor-critic policy: use --algo ppo")
    if steps < 1:
        raise ValueError(f"imitation steps must be >= 1, got {steps}")
    norm = env if isinstance(env, VecNormalize) else None
    n = env.num_envs
    obs = env.reset()
    raw_obs, labels, rewards, dones = [], [], [], []
    lost = 0
    for _ in range(max(steps // n, 1)):
        teacher = level.teacher_actions()
        raw_obs.append(norm.get_original_obs() if norm is not None else obs)
        labels.append(teacher)
        act = np.clip(teacher + noise * rng.standard_normal(teacher.shape), -1.0, 1.0).astype(np.float32)
        obs, reward, done, infos = env.step(act)
        rewards.append(norm.get_original_reward() if norm is not None else reward)
        dones.append(done)
        lost += sum(1 for d, info in zip(done, infos) if d and not info.get("TimeLimit.truncated", False))
    x = np.concatenate(raw_obs)
    if norm is not None:
        x = norm.normalize_obs(x)
    y = np.concatenate(labels)
    r = np.stack(rewards)
    if norm is not None:
        r = norm.normalize_reward(r)
    g = np.zeros_like(r)
    run = np.zeros(n)
    for t in range(len(r) - 1, -1, -1):  # rewards-to-go, restarting at each episode end
        run = r[t] + gamma * run * (1.0 - dones[t])
        g[t] = run
    keep = np.zeros(r.shape, bool)
    keep[: max(len(r) - RETURN_TAIL, 1)] = True
    policy = model.policy
    xt = torch.as_tensor(x, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.float32)
    gt = torch.as_tensor(g.reshape(-1), dtype=torch.float32)
    kt = torch.as_tensor(keep.reshape(-1))

    def actor_mean(batch: torch.Tensor) -> torch.Tensor:
        latent = policy.mlp_extractor.forward_actor(policy.extract_features(batch, policy.pi_features_extractor))
        return policy.action_net(latent)

    def value(batch: torch.Tensor) -> torch.Tensor:
        latent = policy.mlp_extractor.forward_critic(policy.extract_features(batch, policy.vf_features_extractor))
        return policy.value_net(latent).reshape(-1)

    with torch.no_grad():
        before = float(torch.mean((actor_mean(xt) - yt) ** 2))
    params = [p for name, p in policy.named_parameters() if name != "log_std"]
    optimizer = torch.optim.Adam(params, lr=learning_rate)
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    for _ in range(epochs):
        for idx in torch.randperm(len(xt), generator=gen).split(batch_size):
            loss_pi = torch.mean((actor_mean(xt[idx]) - yt[idx]) ** 2)
            mask = kt[idx]
            loss_v = torch.mean((value(xt[idx][mask]) - gt[idx][mask]) ** 2) if mask.any() else 0.0
            optimizer.zero_grad()
            (loss_pi + 0.5 * loss_v).backward()
            optimizer.step()
    with torch.no_grad():
        after = float(torch.mean((actor_mean(xt) - yt) ** 2))
    return ImitationResult(len(x), before, after, lost)
