# Two tiny trials (high-rise and suburban), the README's main job.
name: smoke
seed: 0
env:
  max_steps: 100
trpo:
  iterations: 6
  batch_size: 2000
  hidden_sizes: [64, 64]
rollout:
  num_workers: 1
  num_envs_per_worker: 20
evaluation:
  eval_every: 3
  episodes: 2
checkpoint:
  checkpoint_every: 3
grid:
  env.radio: [high-rise, suburban]
