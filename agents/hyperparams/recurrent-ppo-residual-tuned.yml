# recurrent-ppo at the residual level over the tuned loop (an attempt at an adaptive agent; no model
# is shipped from it): as ppo-residual-tuned.yml, with an LSTM for the history instead of a frame
# stack. docs/results.md ("Toward an adaptive agent") has its validation numbers:
#   eddy-gym train --algo recurrent-ppo --action residual --config agents/hyperparams/recurrent-ppo-residual-tuned.yml \
#       --eval-every 200000 --eval-trials 10 --eval-also none --seed 0 --out DIR
EddySphere-5coil-v0: &config
  n_envs: 32
  n_timesteps: !!float 1e6
  policy: MlpLstmPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    trajectory: cube
    randomize: wide
  env_wrapper:
    - agents.action_levels.ResidualAction: {residual_scale: 2.0e-5, strategy: min-power, observer: force-scale, tuning: tuned, ekf_estimate: true, error_integral: true, observer_gain: true}
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 1.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {log_std_init: -2.5, net_arch: [64], lstm_hidden_size: 64}
EddySphere-4coil-v0: *config
