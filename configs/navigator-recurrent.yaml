# Beyond the paper: a navigator with a memory of its own instead of a hand-written estimator.
# The policy is a GRU (trpo.policy: gru) that reads, every slot, the users' RSS and what the UAV
# measures of itself (env.observe_odometry: displacement since the start, altitude, geofence
# contact); no belief filter, no position. The cluster is anywhere (a new centre every episode),
# and the privileged critic sees the UAV's position and the centre in training only. The learner
# replays each env's 500 slots in chunks of 50 from the states the sampler stored (truncated
# BPTT), and its FVP runs on a fifth of the chunks. Both radios, 3 seeds, 3000 iterations (30 M
# steps per trial); one seed's pair takes ~31 min per trial on a 2-core AMD EPYC (family 26,
# AVX-512 BF16, 0.58 s per iteration). Evaluate it as the other navigators, over placements
# training never drew: uavbs evaluate <storage>/navigator-recurrent --placements 10 --episodes 10
# --seed 20000. The variant with the auxiliary task (the GRU regresses the cluster's offset; see
# docs/navigator.md, "an auxiliary task"): --set name=navigator-recurrent-aux
# --set trpo.aux_epochs=2 --set trpo.value_norm_preserve=false. What it learns:
# docs/navigator.md ("A memory of its own").
name: navigator-recurrent
env:
  reward: r1
  action_map: altitude
  squash: tanh
  observe_odometry: true
  critic_position: true
  critic_center: true
  cluster_center: random
trpo:
  iterations: 3000
  batch_size: 10000
  policy: gru
  fvp: double_backprop
  recurrent_size: 64
  hidden_sizes: [64, 64]
  bptt_length: 50
  fvp_fraction: 0.2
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
