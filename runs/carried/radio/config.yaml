name: radio
seed: 0
env:
  area_half_width: 2000.0
  h_min: 40.0
  h_max: 150.0
  v_min: 0.0
  v_max: 100.0
  dt: 1.0
  max_steps: 500
  cluster_center:
  - 1500.0
  - 1500.0
  cluster_radius: 100.0
  num_users: 10
  user_speed: 1.5
  start: random
  radio: high-rise
  beamwidth: 1.0471975511965976
  main_lobe_const: 2.6
  side_lobe_ratio: 100.0
  carrier_frequency: 2000000000.0
  noise_dbm: -170.0
  uav_power: 1.0
  user_power: 1.0
  nakagami_m: 10.0
  reward: r1
  rss_term: db
  penalty_coef: 5.0
  r1_violation_scale: 0.1
  snr_weight: 0.01
  history: 1
  observe_position: false
  observe_odometry: false
  observe_belief: false
  belief_mode: false
  belief_heading: false
  belief_heading_scale: velocity
  belief_cell: 100.0
  belief_profile: model
  belief_calibration_steps: 2000000
  critic_center: false
  critic_position: false
  action_map: affine
  shaping_weight: 0.0
  shaping_gamma: 0.99
  squash: none
  action_offset: none
trpo:
  iterations: 4000
  batch_size: 10000
  max_kl: 0.02
  gamma: 0.99
  gae_lambda: 0.94
  bootstrap_truncation: true
  normalize_advantages: true
  cg_iters: 10
  cg_damping: 0.1
  cg_residual_tol: 1.0e-10
  backtrack_coef: 0.8
  backtrack_iters: 10
  fvp: analytic
  fvp_fraction: 1.0
  fvp_min_states: 1000
  fvp_matmul: auto
  policy: mlp
  recurrent_size: 64
  bptt_length: 50
  hidden_sizes:
  - 400
  - 300
  activation: tanh
  log_std: state
  init: torch
  log_std_min: -20.0
  log_std_max: 2.0
  log_std_init: 0.0
  value_lr: 0.001
  value_epochs: 5
  value_minibatch: 256
  value_matmul: auto
  concurrent_value_fit: false
  value_target: returns
  value_normalization: true
  value_norm_rate: 0.1
  max_nonfinite_updates: 3
rollout:
  env_id: uavbs/UAVBS-v0
  num_workers: 1
  num_envs_per_worker: 20
  sample_timeout_s: 300.0
  max_worker_restarts: 3
  worker_cpus: 0.5
  learner_cpus: 0.5
evaluation:
  eval_every: 200
  episodes: 2
  seed: 10000
checkpoint:
  checkpoint_every: 25
grid:
  seed:
  - 4
  - 5
  env.radio:
  - suburban
max_concurrent_trials: 0
trial_retries: 2
