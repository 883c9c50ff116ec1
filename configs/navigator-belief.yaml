# Beyond the paper: configs/navigator.yaml plus the belief observation: an RSS Bayes
# filter's estimate of where the cluster is relative to the UAV and its spread, from the RSS, the
# UAV's own displacement and the geofence, with the radio model's RSS profile; never the position
# (uavbs/sim/belief.py). 400 iterations = 4 M steps per trial, 3 seeds, both radios.
name: navigator-belief
env:
  reward: r1
  history: 8
  action_map: cartesian
  squash: tanh
  critic_position: true
  observe_belief: true
trpo:
  iterations: 400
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
grid:  # seeds first: trials run in grid order
  seed: [0, 1, 2]
  env.radio: [high-rise, suburban]
