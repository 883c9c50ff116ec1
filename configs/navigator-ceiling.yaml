# Beyond the paper, the sanity ceiling: configs/navigator.yaml with the UAV's position in
# the policy's observation (`observe_position`; the critic then sees it too): how close this TRPO
# agent gets to flying straight to the cluster when the information is handed to it.
# 250 iterations (2.5 M steps), 3 seeds, both radios.
name: navigator-ceiling
env:
  reward: r1
  history: 8
  action_map: cartesian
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
grid:  # seeds first: trials run in grid order
  seed: [0, 1, 2]
  env.radio: [high-rise, suburban]
