# Beyond the paper, the sanity ceiling with the altitude action: configs/navigator-ceiling.yaml
# with `action_map: altitude` (as configs/navigator-altitude.yaml), high-rise, 3 seeds, 250 iterations.
name: navigator-ceiling-altitude
env:
  reward: r1
  history: 8
  radio: high-rise
  action_map: altitude
  squash: tanh
  observe_position: true
trpo:
  iterations: 250
  batch_size: 10000
  fvp_fraction: 0.1
  fvp_matmul: auto
  value_matmul: auto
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
grid:
  seed: [0, 1, 2]
