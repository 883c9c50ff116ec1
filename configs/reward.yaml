# The paper's first experiment (Figs. 1-2, "Impact of Reward Function"): high-rise,
# r1 vs r2, 6 seeds, the paper's TRPO settings and 4000 iterations of N = 10 000.
name: reward
env:
  radio: high-rise
trpo:
  iterations: 4000
  batch_size: 10000
  # bfloat16 matmuls (float32 accumulation) in the FVP and the value fit where the CPU has AMX or
  # AVX-512 BF16, float32 elsewhere (emulated bfloat16 is slower); the KL and the line search in
  # float32, as docs/spec.md §5 allows (tests bound the error; docs/learning.md: no loss)
  fvp_matmul: auto
  value_matmul: auto
rollout:
  num_workers: 1
  num_envs_per_worker: 20  # 20 whole episodes of T = 500 per batch (Algorithm 1)
evaluation:
  eval_every: 200
  episodes: 2
checkpoint:
  checkpoint_every: 25
grid:  # seeds first: trials run in grid order, so every curve gets its seeds early
  seed: [0, 1, 2, 3, 4, 5]
  env.reward: [r1, r2]
