# Beyond the paper: configs/navigator-anywhere-clip.yaml with three times the batch (60 envs of
# whole 500-slot episodes, N = 30 000) and a third of the iterations: the same 20 M steps per
# trial (666 iterations, 19.98 M), in fewer, less noisy trust-region steps; see docs/navigator.md
# ("A larger batch"). Cluster anywhere, both radios, 3 seeds. A pair side by side, alone on a
# 2-core AMD EPYC without AMX (family 26, model 2), took median time_iteration 3.2–3.4 s
# (36–41 min per trial). Run a seed and radio at a time, e.g.
# uavbs train configs/navigator-anywhere-clip-batch30k.yaml --set 'grid.seed=[0]' \
#   --set 'grid.env.radio=[high-rise]' --storage ~/uavbs-runs
# and evaluate over placements training never used:
# uavbs evaluate runs/navigator-anywhere-clip-batch30k --placements 10 --episodes 10 --seed 20000
name: navigator-anywhere-clip-batch30k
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
  iterations: 666
  batch_size: 30000
  fvp_fraction: 0.1
  fvp_matmul: auto
  value_matmul: auto
  value_target: returns
  log_std: parameter
  init: orthogonal
rollout:
  num_workers: 1
  num_envs_per_worker: 60
evaluation:
  eval_every: 100
  episodes: 4
checkpoint:
  checkpoint_every: 25
grid:  # seeds first: trials run in grid order
  seed: [0, 1, 2]
  env.radio: [high-rise, suburban]
