default:
  policy: MlpPolicy
  normalize: true
  eval_freq: 100000
  n_eval_episodes: 20
  checkpoint_freq: 100000
ActiveCaster-v0:
  n_timesteps: 1200000
  n_envs: 4
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: {linear: 3e-4}
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: tanh
    log_std_init: -1.0
