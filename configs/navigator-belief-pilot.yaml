# Beyond the paper (#15), pilot: configs/navigator.yaml plus the belief observation (an RSS Bayes
# filter's estimate of where the cluster is relative to the UAV, from the RSS and the UAV's own
# displacement; uavbs/sim/belief.py). 300 iterations = 3 M steps, one seed, both radios.
name: navigator-belief-pilot
env:
  reward: r1
  history: 8
  action_map: cartesian
  squash: tanh
  critic_position: true
  observe_belief: true
trpo:
  iterations: 300
  batch_size: 10000
  fvp_fraction: 0.1
  fvp_matmul: bfloat16
  value_matmul: bfloat16
  value_target: lambda_returns
  log_std: parameter
  init: orthogonal
rollout:
  num_workers: 1
  num_envs_per_worker: 20
evaluation:
  eval_every: 50
  episodes: 4
checkpoint:
  checkpoint_every: 25
grid:
  env.radio: [high-rise, suburban]
