# The paper's case study: every field of core.config.ProblemConfig, equal to ProblemConfig().
# Load with `selftrig <command> --config paper` (the default) or the node parameter problem:=paper;
# change single fields with `--set KEY=VALUE` (e.g. --set cost.sampling_cost=5).
gains:                       # tracking law (18): v = v_r cos x3 + k1 x1, w = w_r + k2 v_r sinc(x3) x2 + k3 x3
  k1: 1.5
  k2: 1.2
  k3: 1.1
cost:
  q: [0.1, 0.1, 0.1]         # diagonal of Q (tracking error x1, x2, x3)
  r: [0.1, 0.1]              # diagonal of R (input v, w)
  sampling_cost: 15.0        # S: cost of one transmission
  gamma: 0.96                # discount per second (smdp) or per transmission (per_transmission)
  discounting: smdp          # smdp | per_transmission
noise:
  e_w_half_width: [0.3, 0.3]              # e_w ~ U([-a, a]^2): reference velocity error [m/s, rad/s]
  nu_half_width: [0.15, 0.15, 0.15]       # nu ~ U([-b, b]^3): measurement noise [m, m, rad]
domain:                      # training / evaluation domain
  x_half_width: 100.0        # x1, x2 in [-x_half_width, x_half_width] [m]
  v_r_range: [0.2, 2.4]      # transmitted v_r [m/s]
  w_r_range: [-0.2, 2.4]     # transmitted w_r [rad/s]
tau_min: 0.01                # smallest transmission interval [s]
tau_max: lmi                 # stabilising bound: lmi | mati | constant:VALUE
