# Beyond the paper (#15), the sanity ceiling: the navigator's setup with the UAV's position in the
# observation (`observe_position`): how close TRPO gets to flying straight to the cluster when
# the information is handed to it. High-rise r1, one seed, 150 iterations (1.5 M steps).
name: navigator-ceiling
env:
  radio: high-rise
  reward: r1
  action_map: cartesian
  squash: tanh
  observe_position: true
trpo:
  iterations: 150
  batch_size: 10000
  fvp_fraction: 0.1
  fvp_matmul: bfloat16
  value_matmul: bfloat16
  value_target: lambda_returns
  log_std: parameter
  init: orthogonal
rollout:
  num_workers: 1
  num_envs_per_worker: 20
evaluation:
  eval_every: 50
  episodes: 4
checkpoint:
  checkpoint_every: 25
