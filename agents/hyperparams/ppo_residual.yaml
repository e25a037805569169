# PPO hyperparameters of the residual policies `ppo` and `ppo/residual-wheels` (agents/policies/):
#   active-caster train --algo ppo --config agents/hyperparams/ppo_residual.yaml \
#       --env-config action_mode=twist effort_weight=0.005 success_bonus=30 --seed 0
# (`ppo`; `ppo/residual-wheels` in the env's default action mode, wheels).
# The policy corrects the resolved-rate controller (residual: 0.25 of the action box), which
# already reaches the goal, so the updates are kept small (learning rate 1e-4, 5 epochs, clip 0.1,
# target_kl 0.01, exploration std 0.14): with larger steps the policy drifts away from the
# controller it corrects. The reward weights: with the default effort weight the effort of driving
# faster costs about what finishing earlier gains, so the return would not reward the task metric
# (time to goal).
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
