# Beyond the paper: configs/navigator-calibrated.yaml with the cluster anywhere. Every episode
# draws a new cluster centre, uniform over the square less the cluster radius
# (env.cluster_center: random), so the policy cannot learn where the users are, only how to find
# them from its belief. The privileged critic also sees the episode's centre (critic_center).
# Both radios, 3 seeds, 300 iterations (3 M steps per trial). Evaluate it over placements drawn
# from a seed training never used: uavbs evaluate <storage>/navigator-anywhere --placements 20.
name: navigator-anywhere
env:
  reward: r1
  history: 8
  action_map: altitude
  squash: tanh
  critic_position: true
  critic_center: true
  cluster_center: random
  observe_belief: true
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
