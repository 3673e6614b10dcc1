"""Bellman backups per second: core.dp.bellman.BellmanOperator against a straightforward scipy version.

Both back up the same value function at the same states (x uniform on [-1, 1]^2 x [-pi, pi],
w_hat uniform on the Domain box):

* batched: ``BellmanOperator`` with its default settings (3x3 Simpson over e_w, 12-point tau
  grid refined by 2 golden-section searches of 16 steps, closed-form flow, 8-node
  Gauss-Legendre running cost), all states in one call;
* naive: per state, ``scipy.optimize.minimize_scalar(method="bounded")`` over
  [tau_min, tau_max(w_hat)], each objective evaluation integrating, per Simpson node, the
  augmented ODE (x, running cost) with ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-8). It
  uses the same control law, e_w rule, successor clipping and value lower bound (core functions),
  so only the flow, the integral and the minimisation differ.

The naive version runs on a small subset; rates are per state. Correctness cross-check: (a) Q at
the naive minimiser, batched vs. naive (pure numerics of flow and integral), and (b) the backed-up
values V, whose difference also contains the two minimisers' tolerances.

    .venv/bin/python benchmarks/bench_bellman.py [--states 20000] [--naive-states 20] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from selftrig_ros.core.dp.bellman import BellmanOperator, clip_states
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.dynamics.model import control_law, error_derivative, wrap_angle
from selftrig_ros.core.paths import default_models_dir
from selftrig_ros.core.stability.taumax import make_tau_max

TARGET_SPEEDUP = 100.0
Q_RELATIVE_TOLERANCE = 1e-6  # same tau: only the ODE solver's error (rtol 1e-8) separates them
V_RELATIVE_TOLERANCE = 1e-3  # minimum over tau: also the two minimisers' bracket tolerances
ODE_RTOL = 1e-8


def quadratic_bowl(features: np.ndarray) -> np.ndarray:
    """Fixed stand-in value function (N, 5) -> (N,): 50 + 20 (x1^2 + x2^2) + 5 x3^2 [cost units]."""
    return 50.0 + 20.0 * (features[:, 0] ** 2 + features[:, 1] ** 2) + 5.0 * features[:, 2] ** 2


def value_function(problem: ProblemConfig, tau_max) -> tuple[callable, str]:
    """The trained network models/value_net.pt when present, else :func:`quadratic_bowl`; and which."""
    path = default_models_dir() / "value_net.pt"
    if path.exists():
        from selftrig_ros.core.models import load_value_network

        network, _ = load_value_network(path, problem, tau_max)
        return network.predict, f"trained network {path.name}"
    return quadratic_bowl, "quadratic bowl 50 + 20 (x1^2 + x2^2) + 5 x3^2 (models/value_net.pt missing)"


def sample_states(problem: ProblemConfig, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States (count, 3) and references (count, 2), uniform on the benchmark box."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-1.0, 1.0, (count, 2)), rng.uniform(-np.pi, np.pi, count)])
    w_hat = np.column_stack([rng.uniform(*problem.domain.v_r_range, count),
                             rng.uniform(*problem.domain.w_r_range, count)])
    return x, w_hat


class NaiveBackup:
    """One state at a time with solve_ivp and minimize_scalar (the reference implementation)."""

    def __init__(self, operator: BellmanOperator, value_fn) -> None:
        self.operator = operator
        self.problem = operator.problem
        self.value_fn = value_fn
        self.e_w, self.weights = operator.expectation_rule
        self.evaluations = 0  # objective evaluations (each one e_w rule = M ODE solves)

    def _interval(self, x: np.ndarray, u: np.ndarray, w_true: np.ndarray, tau: float) -> tuple[float, np.ndarray]:
        """(running cost, x(tau)) by integrating the augmented ODE."""
        cost = self.problem.cost
        q, r = np.asarray(cost.q), np.asarray(cost.r)
        rate = cost.log_gamma if cost.discounting == "smdp" else 0.0
        input_cost = float(u @ (r * u))

        def rhs(s: float, z: np.ndarray) -> np.ndarray:
            state = z[:3]
            wrapped = np.array([state[0], state[1], wrap_angle(state[2])])
            dx = error_derivative(state, u, w_true)
            return np.append(dx, np.exp(rate * s) * (wrapped @ (q * wrapped) + input_cost))

        solution = solve_ivp(rhs, (0.0, tau), np.append(x, 0.0), method="RK45", rtol=ODE_RTOL, atol=1e-10)
        end = solution.y[:, -1]
        return float(end[3]), end[:3]

    def q_value(self, x: np.ndarray, w_hat: np.ndarray, tau: float) -> float:
        self.evaluations += 1
        u = control_law(x[None], w_hat[None], self.problem.gains)[0]
        running, ends = [], []
        for e_w in self.e_w:
            cost, end = self._interval(x, u, w_hat - e_w, tau)
            running.append(cost)
            ends.append(end)
        ends, _ = clip_states(np.asarray(ends), self.problem.domain.x_half_width)
        features = np.column_stack([ends, np.repeat(w_hat[None], len(ends), axis=0)])
        floor = self.operator.value_lower_bound(w_hat[None])[0]
        v_next = np.maximum(self.value_fn(features), floor)
        outcome = np.asarray(running) + self.problem.cost.sampling_cost + self.operator.discount(tau) * v_next
        return float(outcome @ self.weights)

    def backup(self, x: np.ndarray, w_hat: np.ndarray) -> tuple[float, float]:
        """(V, tau*) at one state."""
        lower, upper = self.operator.bounds(w_hat[None])
        result = minimize_scalar(lambda tau: self.q_value(x, w_hat, tau), bounds=(lower[0], upper[0]),
                                 method="bounded")
        return float(result.fun), float(result.x)


def run(states: int, naive_states: int, seed: int) -> dict:
    problem = ProblemConfig()
    tau_max = make_tau_max("lmi", problem)
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    value_fn, value_name = value_function(problem, tau_max)
    x, w_hat = sample_states(problem, states, seed)
    settings = operator.settings
    nodes = operator.quadrature_nodes
    taus_per_state = settings.tau_grid + settings.refine_starts * (2 + settings.golden_iterations)

    started = time.perf_counter()
    batched = operator(x, w_hat, value_fn)
    batched_s = time.perf_counter() - started

    naive = NaiveBackup(operator, value_fn)
    subset = slice(0, min(naive_states, states))
    started = time.perf_counter()
    naive_results = [naive.backup(xi, wi) for xi, wi in zip(x[subset], w_hat[subset])]
    naive_s = time.perf_counter() - started
    naive_v = np.array([v for v, _ in naive_results])
    naive_tau = np.array([t for _, t in naive_results])
    count = naive_v.size

    # (a) Q at the naive minimiser, both implementations (naive evaluations here are not timed).
    q_batched = operator.q_values(x[subset], w_hat[subset], naive_tau[:, None], value_fn)[0][:, 0]
    q_naive = np.array([naive.q_value(xi, wi, ti) for xi, wi, ti in zip(x[subset], w_hat[subset], naive_tau)])
    q_relative = np.abs(q_batched - q_naive) / np.abs(q_naive)
    # (b) the backed-up values
    v_relative = np.abs(batched.value[subset] - naive_v) / np.abs(naive_v)

    batched_rate = states / batched_s
    naive_rate = count / naive_s
    naive_taus_per_state = (naive.evaluations - count) / count  # the untimed check added one per state
    return {
        "benchmark": "Bellman backups: batched BellmanOperator vs per-state solve_ivp + minimize_scalar",
        "value_function": value_name,
        "tau_max": "lmi",
        "settings": {"simpson_points": settings.simpson_points, "tau_grid": settings.tau_grid,
                     "refine_starts": settings.refine_starts, "golden_iterations": settings.golden_iterations,
                     "time_order": settings.time_order, "e_w_nodes": nodes},
        "batched": {"states": states, "wall_s": batched_s, "backups_per_s": batched_rate,
                    "tau_candidates_per_state": taus_per_state,
                    "state_tau_node_evaluations_per_s": batched_rate * taus_per_state * nodes},
        "naive": {"states": count, "wall_s": naive_s, "backups_per_s": naive_rate,
                  "method": f"solve_ivp RK45 rtol {ODE_RTOL:g} (augmented state) + minimize_scalar bounded",
                  "tau_candidates_per_state": naive_taus_per_state,
                  "state_tau_node_evaluations_per_s": naive_rate * naive_taus_per_state * nodes},
        "speedup": batched_rate / naive_rate,
        "target_speedup": TARGET_SPEEDUP,
        "meets_target": bool(batched_rate / naive_rate >= TARGET_SPEEDUP),
        "cross_check": {
            "states": count,
            "q_at_naive_tau_max_relative_difference": float(q_relative.max()),
            "q_tolerance_relative": Q_RELATIVE_TOLERANCE,
            "v_max_relative_difference": float(v_relative.max()),
            "v_median_relative_difference": float(np.median(v_relative)),
            "v_tolerance_relative": V_RELATIVE_TOLERANCE,
            "batched_v_lower_than_naive": int(np.sum(batched.value[subset] < naive_v)),
            "passed": bool(q_relative.max() <= Q_RELATIVE_TOLERANCE and v_relative.max() <= V_RELATIVE_TOLERANCE),
        },
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=20_000, help="states of the batched backup")
    parser.add_argument("--naive-states", type=int, default=20, help="states of the naive backup (a prefix)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    args = parser.parse_args(argv)
    if args.states < 1 or args.naive_states < 1:
        parser.error(f"--states and --naive-states must be >= 1, got {args.states}, {args.naive_states}")
    result = run(args.states, args.naive_states, args.seed)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"bellman: batched {result['batched']['backups_per_s']:.0f} backups/s, naive "
          f"{result['naive']['backups_per_s']:.2f} backups/s, speed-up {result['speedup']:.0f}x; "
          f"cross-check {'passed' if result['cross_check']['passed'] else 'FAILED'}")
    return result


if __name__ == "__main__":
    main()
