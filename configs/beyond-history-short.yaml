# Beyond the paper: with history 1 the observation (this slot's RSS) says how far the users
# are but not in which direction, so a memoryless policy can only learn a fixed heading.
# history: 4 stacks the last 4 RSS vectors and the last action, from which the RSS gradient
# along the UAV's own motion can be read. High-rise, r1, 3 seeds, the short schedule of
# configs/reward-short.yaml (compare with its r1 trials).
name: beyond-history-short
env:
  radio: high-rise
  reward: r1
  history: 4
trpo:
  iterations: 120
  fvp_fraction: 0.2
  batch_size: 10000
rollout:
  num_workers: 1
  num_envs_per_worker: 20  # 20 whole episodes of T = 500 per batch (Algorithm 1)
evaluation:
  eval_every: 40
  episodes: 2
checkpoint:
  checkpoint_every: 20
grid:
  seed: [0, 1, 2]
