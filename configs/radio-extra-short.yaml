# Beyond the paper: the two radios between high-rise and suburban (dense-urban, urban), r1,
# 3 seeds, the same short schedule as configs/radio-short.yaml; with radio-short it tests
# whether height and distance change monotonically from suburban to high-rise.
name: radio-extra-short
env:
  reward: r1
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
  env.radio: [dense-urban, urban]
  seed: [0, 1, 2]
