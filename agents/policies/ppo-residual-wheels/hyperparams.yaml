default:
  policy: MlpPolicy
  normalize: true
  eval_freq: 50000
  n_eval_episodes: 20
  checkpoint_freq: 50000
ActiveCaster-v0:
  n_timesteps: 600000
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 5
  learning_rate: 1e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.1
  target_kl: 0.01
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  residual: 0.25
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: tanh
    log_std_init: -2.0
