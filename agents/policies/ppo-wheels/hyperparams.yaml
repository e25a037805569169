# PPO hyperparameters of `active-caster train --algo ppo` (layout: agents.hyperparams).
# A `default` block for every env, then blocks keyed by env id; `action_mode` holds per-mode
# overrides. Budgets: `n_timesteps` and `n_envs` are the defaults of --timesteps and --n-envs.
# These are the settings of the shipped policies ppo/twist and ppo/wheels (agents/policies/);
# the residual policy `ppo` has its own file, agents/policies/ppo/hyperparams.yaml.
default:
  policy: MlpPolicy
  normalize: true            # VecNormalize: observations and rewards
  n_envs: 4                  # subprocesses
  eval_freq: 100000          # [timesteps] between evaluations on held-out episodes
  n_eval_episodes: 20
  checkpoint_freq: 100000    # [timesteps]
  residual: 0.0              # > 0 (or --residual): correct the resolved-rate controller

ActiveCaster-v0:
  n_timesteps: 1200000
  n_steps: 512               # per env: a rollout is n_steps x n_envs = 2048 steps (~5 episodes)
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
    log_std_init: -1.0       # exploration std 0.37 of the action box
  action_mode:
    twist:                   # 3 actions, the object twist through the estimated kinematics
      n_timesteps: 1200000
    wheels:                  # 2N wheel rates: the policy must learn the caster kinematics too
      n_timesteps: 1200000
