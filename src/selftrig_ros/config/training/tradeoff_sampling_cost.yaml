# One value network for every sampling cost S in [1e-3, 1e3] on the tradeoff problem's (1, 1)
# segment (the segment model of `selftrig pareto`): the tradeoff scheme (tradeoff.yaml) with S as
# an input. Each batch is split into 8 groups, each backed up at its own S drawn log-uniformly;
# the network learns the excess over S / (1 - gamma^tau_max), the residual sees log S, and the
# quadratic far field is interpolated in log S between 7 knots (one per decade).
#   selftrig train --config tradeoff --training tradeoff_sampling_cost --name value_net_tradeoff_s
seed: 0
batch_size: 4096
max_steps: 700
probe_states: 1000
stopping: greedy_intervals
interval_tolerance: 0.01
check_every: 25
patience: 4
evaluation_steps: 150
evaluation_fit: least_squares
sampling_boxes: [[0.7, 0.4, 0.4], [0.2, 1.5, 1.5], [0.1, 4.0, 3.141592653589793]]
reference_points: [[1.0, 1.0]]
reference_spread: 0.0
sampling_cost_range: [0.001, 1000.0]
cost_groups: 8
step_decay: 150.0
approximator:
  kind: quadratic_residual
  hidden: 64
  window_radius: 1.2
  window_heading: 1.2
  relative_scale: 2.0
  lr: 0.003
  steps_per_fit: 100
  cost_knots: 7
bellman:
  tau_grid: 10
  refine_starts: 1
  golden_iterations: 8
