# Beyond the paper: configs/navigator-anywhere-radial.yaml with env.belief_heading. The mode's
# offset d is divided by the area's half width, so near the cluster (|d| ~ 100 m, 0.05) the net
# needs a large gain to fly at full speed and to stop on the mode; the heading d / max(|d|, v_max·dt)
# is a unit vector until one slot from the mode and 0 on it, so v_max times it is the filter
# policy's velocity, and under the radial squash a gain of ~3 on it flies it.
# Cluster anywhere, the critic also sees the centre; both radios, 3 seeds, 300 iterations
# (3 M steps per trial). Evaluate it over placements training never used:
# uavbs evaluate <storage>/navigator-anywhere-heading --placements 10 --episodes 10 --seed 20000
name: navigator-anywhere-heading
env:
  reward: r1
  history: 8
  action_map: altitude
  squash: radial
  critic_position: true
  critic_center: true
  cluster_center: random
  observe_belief: true
  belief_mode: true
  belief_heading: true
  belief_profile: calibrated
trpo:
  iterations: 300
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
