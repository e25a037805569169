# PPO hyperparameters of `active-caster train --algo ppo` (agents/hyperparams.py: the layout).
# A `default` block for every env, then blocks keyed by env id; `action_mode` holds per-mode
# overrides. Budgets: `n_timesteps` and `n_envs` are the defaults of --timesteps and --n-envs.
default:
  policy: MlpPolicy
  normalize: true            # VecNormalize: observations and rewards
  n_envs: 2
  eval_freq: 50000           # [timesteps] between evaluations on held-out episodes
  n_eval_episodes: 20
  checkpoint_freq: 50000     # [timesteps]

ActiveCaster-v0:
  n_timesteps: 1000000
  n_steps: 1024              # per env: a rollout is n_steps x n_envs steps (about 2 episodes each)
  batch_size: 256
  n_epochs: 10
  learning_rate: {linear: 3e-4}
  gamma: 0.99                # horizon ~100 control steps = 2 s at 50 Hz
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: tanh
    log_std_init: -0.5
  action_mode:
    twist:                   # 3 actions, the object twist: the easier task
      n_timesteps: 1000000
    wheels:                  # 2N wheel rates: the policy must learn the caster kinematics too
      n_timesteps: 3000000
