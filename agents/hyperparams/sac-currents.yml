# sac at the currents level: the env's own action: the agent learns the force inversion itself.
# Trained on random 30 s paths under the default randomization (the nominal plant with its
# trial variation: the condition the paper's controller is tuned for); rewards and observations normalised (VecNormalize).
# rl-baselines3-zoo format, keyed by env id:
#   eddy-gym train --algo sac --action currents --out DIR
#   rl_zoo3 train --algo sac --env EddySphere-5coil-v0 --gym-packages eddy_gym -conf agents/hyperparams/sac-currents.yml
EddySphere-5coil-v0: &config
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    trajectory: random
    trajectory_kwargs: {duration: 30.0}
    randomize: default
  env_wrapper:
    - agents.action_levels.CurrentsAction: {ekf_estimate: true}
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  train_freq: 1
  gradient_steps: 2
  gamma: 0.99
  tau: 0.005
  learning_rate: 3.0e-4
  policy_kwargs: {log_std_init: -2.0, net_arch: [64, 64]}
EddySphere-4coil-v0: *config
