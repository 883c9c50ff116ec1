# Beyond the paper: configs/navigator-belief.yaml with `action_map: altitude` (the
# third action is the target altitude in the band, so the band is never left). Why: with velocity
# actions the trained agents hover ~100 m up, while high-rise's best altitude is the band's top,
# where any upward jitter is a boundary violation that r1 punishes (S × 0.1). High-rise, 3 seeds,
# 300 iterations (3 M steps per trial).
name: navigator-altitude
env:
  radio: high-rise
  reward: r1
  history: 8
  action_map: altitude
  squash: tanh
  critic_position: true
  observe_belief: true
trpo:
  iterations: 300
  batch_size: 10000
  fvp_fraction: 0.1
  fvp_matmul: auto
  value_matmul: auto
  value_target: lambda_returns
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
grid:
  seed: [0, 1, 2]
