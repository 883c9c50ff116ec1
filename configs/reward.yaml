# The paper's first experiment (Figs. 1-2, "Impact of Reward Function"): high-rise,
# r1 vs r2, 6 seeds, the paper's TRPO settings and 4000 iterations of N = 10 000.
name: reward
env:
  radio: high-rise
trpo:
  iterations: 4000
  batch_size: 10000
rollout:
  num_workers: 1
  num_envs_per_worker: 20  # 20 whole episodes of T = 500 per batch (Algorithm 1)
evaluation:
  eval_every: 200
  episodes: 2
checkpoint:
  checkpoint_every: 25
grid:
  env.reward: [r1, r2]
  seed: [0, 1, 2, 3, 4, 5]
