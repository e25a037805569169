# SAC hyperparameters of `active-caster train --algo sac` (layout: agents.hyperparams).
# A `default` block for every env, then blocks keyed by env id; `action_mode` holds per-mode
# overrides. Budgets: `n_timesteps` and `n_envs` are the defaults of --timesteps and --n-envs.
default:
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}   # SAC's entropy term wants raw rewards
  n_envs: 1
  eval_freq: 25000           # [timesteps] between evaluations on held-out episodes
  n_eval_episodes: 20
  checkpoint_freq: 25000     # [timesteps]; the newest checkpoint also keeps the replay buffer

ActiveCaster-v0:
  n_timesteps: 300000
  learning_rate: 3e-4
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs:
    net_arch: [256, 256]
    activation_fn: relu
  action_mode:
    wheels:
      n_timesteps: 600000
