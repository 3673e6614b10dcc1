# Least-squares policy iteration (method lspi) on the (1, 1) segment: the cheap-S members of the
# sampling-cost bank (core.dp.approximators.cost_bank), where value iteration on a network collapses
# onto tau_min (docs/vi_tradeoff.md, "LSPI"). One value per S:
#   selftrig train --config tradeoff --training tradeoff_lspi --set cost.sampling_cost=0.001 \
#     --train-set lspi_start_period=0.15 --name member_S0.001
# Each step evaluates the greedy policy of the last value exactly on a degree-4 polynomial in
# (x1, x2, sin x3, 1 - cos x3) (55 coefficients, one linear solve on 8192 states), with no window
# (window_radius 0): inside the 1.2 m window of quadratic_residual, with the quadratic far field
# beside it, the same run ended 5% above periodic 0.16 s at S = 0.001 (docs/vi_tradeoff.md,
# "LSPI"). The first policy is periodic
# lspi_start_period (the best periodic period at that S is a good choice: a real policy, so its
# value is above V*). The states lie where the loop lives, half within 0.15 m / rad, half within
# 0.6: with a tenth of them spread over the domain's 4 m the start policy's LSTD value was -4.6 at
# the origin (the far field's values, which the quadratic cannot follow, leak into the fixed
# point). Beyond about 1 m the value is the polynomial's extrapolation (docs/vi_tradeoff.md has
# it at far states); the operator and the policy floor it at V_lb.
method: lspi
seed: 0
batch_size: 8192
max_steps: 8
probe_states: 1000
stopping: greedy_intervals
interval_tolerance: 0.01
patience: 2
lspi_start_period: 0.15
sampling_boxes: [[0.5, 0.15, 0.15], [0.5, 0.6, 0.6]]
reference_points: [[1.0, 1.0]]
reference_spread: 0.0
approximator:
  kind: polynomial
  degree: 4
  window_radius: 0.0
bellman:
  tau_grid: 10
  refine_starts: 1
  golden_iterations: 8
