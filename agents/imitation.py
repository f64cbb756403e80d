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

from dataclasses import asdict, dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

__all__ = ["ImitationResult", "imitate", "return_targets"]

RETURN_TAIL = 200
"""Steps before the end of a rollout or a time-limit truncation left out of the critic's targets: their
rewards-to-go are cut short (PPO bootstraps a truncation; here it would be scored as an end)."""


@dataclass(frozen=True)
class ImitationResult:
    """What the warm start did: samples, the actor's mean squared error to the labels (action units) and
    the critic's to its trusted targets (normalised return units), before and after the fit."""

    samples: int
    actor_mse_before: float
    actor_mse_after: float
    critic_mse_before: float
    critic_mse_after: float
    teacher_episodes_lost: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def return_targets(
    rewards: NDArray[np.floating],
    dones: NDArray[np.bool_],
    truncated: NDArray[np.bool_],
    gamma: float,
    tail: int = RETURN_TAIL,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Discounted rewards-to-go of (T, N) time-major rollouts, restarting after each episode end, and
    which of them to trust: not those within ``tail`` steps before the rollout's end or a truncation."""
    r = np.asarray(rewards, dtype=np.float64)
    d = np.asarray(dones, dtype=bool)
    cut = d & np.asarray(truncated, dtype=bool)
    g = np.zeros_like(r)
    run = np.zeros(r.shape[1])
    dist = np.zeros(r.shape[1])  # steps from t to the next cut in its episode (inf: it terminates first)
    keep = np.zeros(r.shape, bool)
    for t in range(len(r) - 1, -1, -1):
        run = r[t] + gamma * run * (1.0 - d[t])
        g[t] = run
        dist = np.where(cut[t], 1.0, np.where(d[t], np.inf, dist + 1.0))
        keep[t] = dist > tail
    return g, keep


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
) -> ImitationResult:
    """Collect ``steps`` env steps (over all envs) under the noisy teacher and fit ``model``'s policy.

    :param model: an SB3 PPO model (an ``ActorCriticPolicy``)
    :param env: its training env (a ``VecEnv``, possibly ``VecNormalize``-wrapped)
    :param level: the env's :class:`~agents.action_levels.ActionLevel`
    :param noise: std of the Gaussian noise on the teacher's action (action units)

    The critic's targets are discounted with the model's own ``gamma``.
    """
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.vec_env import VecNormalize

    if not isinstance(model.policy, ActorCriticPolicy) or getattr(model.policy, "lstm_actor", None) is not None:
        raise ValueError("the imitation warm start fits a feed-forward actor-critic policy: use --algo ppo")
    if steps < 1:
        raise ValueError(f"imitation steps must be >= 1, got {steps}")
    gamma = float(model.gamma)
    norm = env if isinstance(env, VecNormalize) else None
    n = env.num_envs
    obs = env.reset()
    raw_obs: list[NDArray[Any]] = []  # the level's observations are arrays (a Box space), not dicts or tuples
    labels, rewards, dones, truncations = [], [], [], []
    lost = 0
    for _ in range(max(steps // n, 1)):
        teacher = level.teacher_actions()
        raw_obs.append(cast("NDArray[Any]", norm.get_original_obs()) if norm is not None else obs)
        labels.append(teacher)
        act = np.clip(teacher + noise * rng.standard_normal(teacher.shape), -1.0, 1.0).astype(np.float32)
        obs, reward, done, infos = env.step(act)
        rewards.append(norm.get_original_reward() if norm is not None else reward)
        dones.append(done)
        cut = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos])
        truncations.append(cut)
        lost += int(np.sum(done & ~cut))
    x = np.concatenate(raw_obs)
    if norm is not None:
        x = cast("NDArray[Any]", norm.normalize_obs(x))
    y = np.concatenate(labels)
    r = np.stack(rewards)
    if norm is not None:
        r = norm.normalize_reward(r)
    g, keep = return_targets(r, np.stack(dones), np.stack(truncations), gamma)
    policy = model.policy
    xt = torch.as_tensor(x, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.float32)
    gt = torch.as_tensor(g.reshape(-1), dtype=torch.float32)
    kt = torch.as_tensor(keep.reshape(-1))

    # one Tensor, not SB3's (actor, critic) pair: the features extractor is shared (SB3's default; no config unshares it)
    def actor_mean(batch: torch.Tensor) -> torch.Tensor:
        features = cast("torch.Tensor", policy.extract_features(batch, policy.pi_features_extractor))
        latent = policy.mlp_extractor.forward_actor(features)
        return policy.action_net(latent)

    def value(batch: torch.Tensor) -> torch.Tensor:
        features = cast("torch.Tensor", policy.extract_features(batch, policy.vf_features_extractor))
        latent = policy.mlp_extractor.forward_critic(features)
        return policy.value_net(latent).reshape(-1)

    def errors() -> tuple[float, float]:
        with torch.no_grad():
            critic = float(torch.mean((value(xt[kt]) - gt[kt]) ** 2)) if kt.any() else float("nan")
            return float(torch.mean((actor_mean(xt) - yt) ** 2)), critic

    before, critic_before = errors()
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
    after, critic_after = errors()
    return ImitationResult(len(x), before, after, critic_before, critic_after, lost)
