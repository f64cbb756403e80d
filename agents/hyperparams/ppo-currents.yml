# ppo at the currents level: the env's own action: the agent learns the force inversion itself.
# Trained on random 30 s paths under the default randomization (the nominal plant with its
# trial variation: the condition the paper's controller is tuned for); rewards and observations normalised (VecNormalize).
# The shipped recipe starts from an imitation warm start of the SQP allocator's currents (eddy-gym train only;
# the zoo trains from scratch):
#   eddy-gym train --algo ppo --action currents --imitate 200000 --timesteps 300000 --out DIR
# The observation carries the EKF estimate and the integral of its error (the PID's memory); a small
# action noise and learning rate keep PPO from undoing the warm start in its first updates.
# rl-baselines3-zoo format, keyed by env id:
#   rl_zoo3 train --algo ppo --env EddySphere-5coil-v0 --gym-packages eddy_gym -conf agents/hyperparams/ppo-currents.yml
EddySphere-5coil-v0: &config
  n_envs: 32
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    trajectory: random
    trajectory_kwargs: {duration: 30.0}
    randomize: default
  env_wrapper:
    - agents.action_levels.CurrentsAction: {ekf_estimate: true, error_integral: true}
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 1.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {log_std_init: -3.0, net_arch: [64, 64]}
EddySphere-4coil-v0: *config
