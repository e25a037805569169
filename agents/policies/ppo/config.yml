algo: ppo
env_id: ActiveCaster-v0
seed: 0
timesteps: 600000
n_envs: 8
env_config:
  shape: rectangle
  shape_size:
  - 1.2
  - 0.8
  shape_seed: null
  vertices: null
  mass: 30.0
  link_mass: 0.5
  n_casters: 4
  wheel_radius: 0.025
  link_length: 0.0566
  link_angle: 0.7853981633974483
  nominal: null
  placement: uniform
  placement_error: 0.06
  paper_delta:
  - 0.3
  - 0.4
  mu: 0.8
  pivot_friction: 0.0
  max_wheel_speed: 40.0
  max_wheel_torque: 2.0
  physics_rate: 500.0
  control_rate: 50.0
  counts_per_rev: 4096
  pose_rate: 10.0
  pose_position_std: 0.005
  pose_heading_std: 0.005235987755982988
  pose_latency: 0.0
  pose_dropout: 0.0
  pose_outlier: 0.0
  pose_outlier_scale: 0.3
  estimator: steering
  position_prior_std: null
  slip_allowance: 2.0
  action_mode: twist
  max_speed: 0.5
  max_yaw_rate: 1.0
  goal_distance:
  - 0.2
  - 1.0
  goal_turn:
  - -1.5707963267948966
  - 1.5707963267948966
  arena_radius: 2.5
  success_distance: 0.02
  success_angle: 0.03490658503988659
  progress_weight: 10.0
  heading_scale: 0.5
  effort_weight: 0.005
  slip_weight: 1.0
  success_bonus: 30
  out_of_arena_penalty: 10.0
hyperparameters:
  policy: MlpPolicy
  normalize: true
  eval_freq: 50000
  n_eval_episodes: 20
  checkpoint_freq: 50000
  residual: 0.25
  n_steps: 256
  batch_size: 256
  n_epochs: 5
  learning_rate: 0.0001
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.1
  target_kl: 0.01
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch:
      pi:
      - 128
      - 128
      vf:
      - 128
      - 128
    activation_fn: tanh
    log_std_init: -2.0
hyperparameters_file: hyperparams.yaml
