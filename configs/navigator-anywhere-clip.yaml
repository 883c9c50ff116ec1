# Beyond the paper: configs/navigator-anywhere-heading.yaml under the clip squash, at 20 M steps.
# Clip maps the net's velocity output v to v·min(1, 1/|v|) (inside the unit disk it is the
# identity), so a policy flies v_max along the filter's heading with a bounded mean rather than
# one pushed far into a tanh; see docs/navigator.md ("The clip squash"). Cluster anywhere, both
# radios, 3 seeds, 2000 iterations (20 M steps) per trial: ~65 min for a trial, ~70 min for a pair
# side by side (median time_iteration 1.95 s and 2.1 s) on one 2-core AMD EPYC without AMX, ~40 min
# for a pair (1.17 s) on another (family 26, model 2). Run a seed and radio at a time, e.g.
# uavbs train configs/navigator-anywhere-clip.yaml --set 'grid.seed=[1]' \
#   --set 'grid.env.radio=[high-rise]' --storage ~/uavbs-runs
# and evaluate over placements training never used:
# uavbs evaluate runs/navigator-anywhere-clip --placements 10 --episodes 10 --seed 20000
name: navigator-anywhere-clip
env:
  reward: r1
  history: 8
  action_map: altitude
  squash: clip
  critic_position: true
  critic_center: true
  cluster_center: random
  observe_belief: true
  belief_mode: true
  belief_heading: true
  belief_profile: calibrated
trpo:
  iterations: 2000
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
