# Beyond the paper: configs/navigator-anywhere-mode.yaml with env.squash: radial. Under tanh
# squashing of each component, the altitude map's horizontal action (tanh u_x, tanh u_y) can leave
# the speed disk, and r1 cuts a slot's reward by 90% when it does: the policy learns to keep its
# mean well inside and approaches at ~70% of v_max. The radial squash maps u_xy to
# tanh(|u_xy|)·u_xy/|u_xy|, inside the disk whatever the noise, so full speed costs nothing.
# Cluster anywhere, the critic also sees the centre; both radios, 3 seeds, 600 iterations
# (6 M steps per trial). Evaluate it over placements training never used:
# uavbs evaluate <storage>/navigator-anywhere-radial --placements 10 --episodes 10 --seed 20000
name: navigator-anywhere-radial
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
