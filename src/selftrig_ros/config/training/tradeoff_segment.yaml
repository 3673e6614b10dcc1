# The tradeoff scheme (tradeoff.yaml) for the (1, 1) segment alone, the segment model of
# `selftrig pareto`: one member of the sampling-cost bank (core.dp.approximators.cost_bank). One
# network per S, each trained by this preset at its own cost:
#   selftrig train --config tradeoff --training tradeoff_segment --set cost.sampling_cost=S --name member_S
#   selftrig bank member_*.pt --name value_net_tradeoff_s
# Differences from tradeoff.yaml: references at (1, 1) exactly (the segment model transmits the
# nominal reference), so one quadratic without reference slopes, and batches of 2048 states.
# Members at S >= 1, where the optimum is tau_max self-triggering, stop after 100 steps of value
# iteration (max_steps 250 on the command line) instead of 250.
seed: 0
batch_size: 2048
max_steps: 400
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
step_decay: 150.0
checkpoint_every: 25
approximator:
  kind: quadratic_residual
  hidden: 64
  window_radius: 1.2
  window_heading: 1.2
  relative_scale: 2.0
  lr: 0.003
  steps_per_fit: 100
  segments: [[1.0, 1.0]]
bellman:
  tau_grid: 10
  refine_starts: 1
  golden_iterations: 8
