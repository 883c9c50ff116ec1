# Beyond the paper, the sanity ceiling at the RSS-only targets' full budget:
# configs/navigator-ceiling-altitude.yaml (position observed, altitude action, high-rise) for 1000
# iterations (10 M steps per trial) instead of 250; at 250 its Δr was still rising (0.89 of the
# 0.932 target). 3 seeds.
name: navigator-ceiling-long
env:
  reward: r1
  history: 8
  radio: high-rise
  action_map: altitude
  squash: tanh
  observe_position: true
trpo:
  iterations: 1000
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
  eval_every: 100
  episodes: 4
checkpoint:
  checkpoint_every: 25
grid:
  seed: [0, 1, 2]
