# Beyond the paper: configs/navigator-anywhere.yaml with the belief's mode in the observation
# (env.belief_mode). Hovering, the belief is a ring round the start (the RSS gives a distance, not
# a direction) whose mean is the start itself: a policy that reads only the mean and the spread
# has no side to turn to until it has moved, and a fixed-cluster policy turns towards where the
# users were in training. The most likely cell picks a side, as the filter policy does.
# Cluster anywhere, the critic also sees the centre; both radios, 3 seeds, 600 iterations
# (6 M steps per trial). Evaluate it over placements training never used:
# uavbs evaluate <storage>/navigator-anywhere-mode --placements 10 --episodes 10 --seed 20000
name: navigator-anywhere-mode
env:
  reward: r1
  history: 8
  action_map: altitude
  squash: tanh
  critic_position: true
  critic_center: true
  cluster_center: random
  observe_belief: true
  belief_mode: true
  belief_profile: calibrated
trpo:
  iterations: 600
  batch_size: 10000
  fvp_fraction: 0.1
  fvp_matmul: auto
  value_matmul: auto
  value_target: returns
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
grid:  # seeds first: trials run in grid order
  seed: [0, 1, 2]
  env.radio: [high-rise, suburban]
