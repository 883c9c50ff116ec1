# Beyond the paper: a navigator whose memory is a learned histogram filter (trpo.policy:
# histogram). Its state is the evidence over a 16 × 16 grid of the cluster centre's offset from
# the start; each slot adds, per cell, an MLP's reading of the slot's RSS and altitude as a
# function of the UAV's distance to the cell (linear between 30 knots). The structure is the Bayes
# filter's, the measurement model is learned; the policy reads no belief and no position, only
# the RSS and the odometry (env.observe_odometry), as configs/navigator-recurrent.yaml, whose
# settings it keeps but four:
# - bptt_length 0: the learner replays each env's whole rows (one episode per iteration here).
#   The replay is a cumulative sum, so whole rows cost what chunks do; truncated at chunks of 50
#   the auxiliary phase learns nothing;
# - the auxiliary phase of the GRU variant (value_norm_preserve false) with 4 epochs of Adam at
#   3e-3, each one step on the whole batch (minibatches of 5 rows are too noisy for it to learn);
# - the auxiliary phase also fits the posterior's cross-entropy at the true offset
#   (aux_posterior_weight 1), and it alone trains the cell (aux_owns_cell): TRPO's
#   step, bounded in the policy's KL, moves a cell the trunk barely reads far enough to undo it;
#   the phase's Adam also moves the trunk and the heads on its KL term (aux_clones_policy), so
#   that the policy keeps its actions as the posterior sharpens under it;
# - 1500 iterations (15 M steps per trial).
# What it learns: docs/navigator.md ("A learned histogram filter").
name: navigator-recurrent-histogram
env:
  reward: r1
  action_map: altitude
  squash: tanh
  observe_odometry: true
  critic_position: true
  critic_center: true
  cluster_center: random
trpo:
  iterations: 1500
  batch_size: 10000
  policy: histogram
  fvp: double_backprop
  hidden_sizes: [64, 64]
  bptt_length: 0
  fvp_fraction: 0.2
  value_matmul: auto
  value_target: returns
  value_norm_preserve: false
  log_std: parameter
  init: orthogonal
  aux_epochs: 4
  aux_lr: 0.003
  aux_minibatch_chunks: 20
  aux_posterior_weight: 1.0
  aux_owns_cell: true
  aux_clones_policy: true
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
