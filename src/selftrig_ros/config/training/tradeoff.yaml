# Value iteration for the tradeoff preset (docs/vi_tradeoff.md items 8 and 9). With S = 0.01 the
# greedy rule is protected against "transmit again at once" by a margin of S (0.7% of V), so the
# value has to be accurate to well below S where the closed loop lives (|x| <~ 0.2 m):
# - approximator quadratic_residual: a positive semi-definite quadratic per case-study segment
#   (the far field, a bowl that cannot flatten), its coefficients affine in the reference's offset
#   from the segment, plus a tanh network inside a 1.2 m / 1.2 rad window;
# - 150 steps of fitted evaluation of the tau_max policy first, each an exact least-squares solve
#   of the quadratics (V^0 = V_tau_max >= V*, value iteration then starts from above);
# - fitted value iteration on batches concentrated where the loop lives (70% within 0.4 m /
#   0.4 rad; what stops the downward drift of the fitted iteration, item 8), 100 Adam steps per
#   batch, step lr / (1 + i / 150);
# - the greedy-interval rule (p10/50/90 on the probe set moving by less than 0.01 tau_max over
#   25 steps, 4 checks in a row) did not fire on this run; the budget of 400 steps (250 of value
#   iteration) stops it. That budget is where one measured run was best, not a stopping rule: the
#   fitted iteration still drifts (J at (1, 1) +4.3%, +1.3%, +12.4% after 150, 250, 350 steps of
#   value iteration; docs/vi_tradeoff.md item 9).
# References: the three case-study segments, each +- 0.3 (the reference disturbance plus the
# sensor's w_hat noise).
seed: 0
batch_size: 4096
max_steps: 400
probe_states: 1000
stopping: greedy_intervals
interval_tolerance: 0.01
check_every: 25
patience: 4
evaluation_steps: 150
evaluation_fit: least_squares
sampling_boxes: [[0.7, 0.4, 0.4], [0.2, 1.5, 1.5], [0.1, 4.0, 3.141592653589793]]
reference_points: [[1.0, 1.0], [0.6, 0.15], [2.0, 2.0]]
reference_spread: 0.3
step_decay: 150.0
approximator:
  kind: quadratic_residual
  hidden: 64
  window_radius: 1.2
  window_heading: 1.2
  relative_scale: 2.0
  lr: 0.003
  steps_per_fit: 100
  segments: [[1.0, 1.0], [0.6, 0.15], [2.0, 2.0]]
  reference_slopes: true
bellman:
  tau_grid: 10
  refine_starts: 1
  golden_iterations: 8
