# Beyond the paper: an RSS-only navigator. The policy sees only the last 8 RSS vectors and
# its last action; the value net also sees the UAV's position (a privileged critic, training
# only). Squashed Cartesian velocities (0 hovers, no overshoot trap), sb3's algorithmic choices
# and the speed set; 1000 iterations = 10 M steps per trial, r1,
# high-rise and suburban, 3 seeds. The pilots that chose this: docs/navigator.md.
name: navigator
env:
  reward: r1
  history: 8
  action_map: cartesian
  squash: tanh
  critic_position: true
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
grid:  # seeds first: trials run in grid order, so every curve gets its seeds early
  seed: [0, 1, 2]
  env.radio: [high-rise, suburban]
