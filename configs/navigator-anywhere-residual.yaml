# Beyond the paper: configs/navigator-anywhere-radial.yaml with env.action_offset: belief-mode.
# The policy learns a residual on the Bayes filter policy: the env flies the filter policy's
# action (full speed towards the belief's most likely cell, at h_max) plus the policy's squashed
# action, projected into the speed disk. A zero action is the filter policy, so training starts
# where the filter is and learns what it does not: where to hover, at what height, and when to
# leave the mode. The first σ is smaller than the other navigators' (e^-1 against 1), so the first
# rollouts stay near the filter policy. In 300-iteration high-rise pilots the learned residual
# scored 0.876-0.889 held out, below the zero residual's 0.901 (docs/navigator.md).
# Cluster anywhere, the critic also sees the centre; both radios, 3 seeds, 600 iterations
# (6 M steps per trial). Evaluate it over placements training never used:
# uavbs evaluate <storage>/navigator-anywhere-residual --placements 10 --episodes 10 --seed 20000
name: navigator-anywhere-residual
env:
  reward: r1
  history: 8
  action_map: altitude
  squash: radial
  action_offset: belief-mode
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
  log_std_init: -1.0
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
