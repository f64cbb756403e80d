# ppo at the force level, trained from scratch: no imitation warm start (never pass --imitate with this file).
# The agent asks for a force (hover + force_scale * a, N); the SQP allocator finds the currents.
# What makes it learn where the warm-started recipe's noise would not: a wide initial action noise
# (log_std_init -1: about 37 uN per axis, against 3 uN in ppo-force.yml), a larger learning rate decaying
# linearly to zero (lin_3e-4) and 4M steps. Trained on random 30 s paths (each starts with 5 s at rest)
# under the default randomization; rewards and observations normalised (VecNormalize). The recipe was
# chosen on the validation seeds (cube seeds 5000 onwards, default and nominal).
#   eddy-gym sweep --algo ppo --action force --config agents/hyperparams/ppo-force-scratch.yml --seeds 3 \
#       --eval-every 500000 --eval-trials 5 --eval-also none --select best --out runs/sweep-scratch
# rl-baselines3-zoo format, keyed by env id:
#   rl_zoo3 train --algo ppo --env EddySphere-5coil-v0 --gym-packages eddy_gym -conf agents/hyperparams/ppo-force-scratch.yml
EddySphere-5coil-v0: &config
  n_envs: 32
  n_timesteps: !!float 4e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    trajectory: random
    trajectory_kwargs: {duration: 30.0}
    randomize: default
  env_wrapper:
    - agents.action_levels.ForceAction: {force_scale: 1.0e-4, ekf_estimate: true, error_integral: true}
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {log_std_init: -1.0, net_arch: [64, 64]}
EddySphere-4coil-v0: *config
