# Tracking dominates, transmissions are cheap: Q = I, R = 0.01 I, S = 0.01, on a smaller
# domain (|x1|, |x2| <= 4 m: the case study's errors stay below 1 m, and the grid optimum, the
# Pareto sweep and the value iteration of README were all measured on that box). Everything
# else as the paper preset.
gains:
  k1: 1.5
  k2: 1.2
  k3: 1.1
cost:
  q: [1.0, 1.0, 1.0]
  r: [0.01, 0.01]
  sampling_cost: 0.01
  gamma: 0.96
  discounting: smdp
noise:
  e_w_half_width: [0.3, 0.3]
  nu_half_width: [0.15, 0.15, 0.15]
domain:
  x_half_width: 4.0
  v_r_range: [0.2, 2.4]
  w_r_range: [-0.2, 2.4]
tau_min: 0.01
tau_max: lmi
