# Beyond the paper, pilot 2: navigator-pilot.yaml with a privileged critic (the value net
# also sees the position; the policy only RSS) and a stronger distance shaping. Squashed Cartesian
# actions, sb3's algorithmic choices and the speed set; 150 iterations, high-rise r1, one seed.
name: navigator-pilot-critic
env:
  radio: high-rise
  reward: r1
  action_map: cartesian
  squash: tanh
  critic_position: true
trpo:
  iterations: 150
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
  env.history: [1, 16]
  env.shaping_weight: [0.0, 5.0]
