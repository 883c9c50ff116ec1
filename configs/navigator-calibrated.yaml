# Beyond the paper: configs/navigator-altitude.yaml with the belief filter's RSS profile
# measured, not derived: before training a calibration campaign hovers 2 M slots at random points
# of the world with a known position and tabulates the slot's mean RSS against distance and height
# (env.belief_profile: calibrated, uavbs/sim/calibration.py). So nothing the agent sees comes from
# the propagation formulas of docs/spec.md §2. Both radios, 3 seeds, 300 iterations (3 M steps per trial).
# The value net regresses R̂, not the λ-returns of the other navigator configs: with λ-returns
# (Â + V, bootstrapped from V) 2 of 3 high-rise seeds' critics stayed constant (explained
# variance 0 for all 300 iterations) and those seeds never learned; the same seed with R̂ learns.
name: navigator-calibrated
env:
  reward: r1
  history: 8
  action_map: altitude
  squash: tanh
  critic_position: true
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
