# ppo at the residual level: the agent corrects the PID force request by up to residual_scale (N) per axis.
# The baseline underneath is the strongest classical one we ship: the force-scale observer (an EKF
# that also estimates the force gain) with min-power allocation, which alone loses none of 100 wide
# cube trials; 30 uN of authority keeps a residual from spoiling nominal tracking.
# Trained on random 30 s paths under the wide randomization (where the paper's controller loses
# trials in the first seconds); rewards and observations normalised (VecNormalize).
# rl-baselines3-zoo format, keyed by env id:
#   eddy-gym train --algo ppo --action residual --timesteps 400000 --eval-also none --out DIR
# (--eval-also none: the checkpoint is chosen on the nominal plant too, where a residual can only cost)
#   rl_zoo3 train --algo ppo --env EddySphere-5coil-v0 --gym-packages eddy_gym -conf agents/hyperparams/ppo-residual.yml
EddySphere-5coil-v0: &config
  n_envs: 32
  n_timesteps: !!float 4e5
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    trajectory: random
    trajectory_kwargs: {duration: 30.0}
    randomize: wide
  env_wrapper:
    - agents.action_levels.ResidualAction: {residual_scale: 3.0e-5, strategy: min-power, observer: force-scale, ekf_estimate: true}
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {log_std_init: -2.0, net_arch: [64, 64]}
EddySphere-4coil-v0: *config
