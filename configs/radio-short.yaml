# Shorter variant of configs/radio.yaml with the same shape: 120 iterations (1.2 M steps per trial)
# and the Fisher-vector product on 20% of each batch (as OpenAI Baselines' TRPO does), so
# the 12 trials fit in about half an hour on 2 cores.
name: radio-short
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
  env.radio: [high-rise, suburban]
  seed: [0, 1, 2, 3, 4, 5]
