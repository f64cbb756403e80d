# ppo at the residual level over the tuned loop (an attempt at an adaptive agent; no model is shipped
# from it): the agent corrects the tuned loop's force request (force-scale observer, min-power
# allocation, tuning: tuned, the strongest classical controller under wide randomization) by up to
# residual_scale (N) per axis, reading the observer's gain estimate, the filter's estimate and its
# error integral, four frames deep. Trained on the cube itself under the wide randomization; a small
# initial action noise and learning rate so that training starts from the controller underneath.
# docs/results.md ("Toward an adaptive agent") has its validation numbers:
#   eddy-gym train --algo ppo --action residual --config agents/hyperparams/ppo-residual-tuned.yml \
#       --eval-every 200000 --eval-trials 10 --eval-also none --seed 0 --out DIR
EddySphere-5coil-v0: &config
  n_envs: 32
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    trajectory: cube
    randomize: wide
  env_wrapper:
    - agents.action_levels.ResidualAction: {residual_scale: 2.0e-5, strategy: min-power, observer: force-scale, tuning: tuned, ekf_estimate: true, error_integral: true, observer_gain: true, frame_stack: 4}
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 1.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {log_std_init: -2.5, net_arch: [64, 64]}
EddySphere-4coil-v0: *config
