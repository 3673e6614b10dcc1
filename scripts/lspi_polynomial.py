"""Least-squares policy iteration on a polynomial value basis, one segment (docs/vi_tradeoff.md, "LSPI").

Not product code: the experiment behind the LSPI section of docs/vi_tradeoff.md, on core APIs
only, so that its numbers can be re-run. The segment model of core.dp.reference_optimum
(w_hat = (1, 1), `tradeoff` with ``domain.x_half_width = 4`` and ``--sampling-cost``).

V(x) = sum_j theta_j phi(x)^e_j, every monomial of phi = (x1, x2, sin x3, 1 - cos x3) of degree
<= ``--degree`` (15 functions at degree 2, 70 at 4). The basis is linear in theta, so a policy
pi is evaluated exactly on it by LSTD: with c(x) = E[running cost] + S and the successor
features E[phi(x')] of the interval pi(x) (both from BellmanOperator.q_values, over its e_w
rule), theta solves Phi'(Phi - gamma^pi Phi_next) theta = Phi' c on a batch of states. No
stochastic fit is involved: the greedy rule at S = 0.001 needs the value right to about S
(0.1% of V), which a network trained by Adam did not reach.

1. Policy 0: periodic ``--period`` (a real policy: its value is an upper bound of V*).
2. ``--iterations`` times: the greedy intervals of V (core.policies.AdpPolicy.intervals) on a
   fresh batch, then LSTD of that policy.
3. After each iteration the greedy policy's closed loop (core.dp.reference_optimum.segment_closed_loop,
   from (0, 0.5, 0), 120 s, common random numbers with the periodic baselines and, with
   ``--grid``, with the grid optimum (core.dp.reference_optimum.solve, its ADP rule).

States are drawn from a mixture of boxes (``--mixture`` shares of ``--boxes`` half widths, in m
for x1, x2 and rad for x3, capped at pi).

    .venv/bin/python scripts/lspi_polynomial.py --sampling-cost 0.001 --period 0.15 --degree 4
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.dp import reference_optimum as ro
from selftrig_ros.core.dp.bellman import BellmanOperator
from selftrig_ros.core.evaluation.simulation import CASE_STUDY_INITIAL_ERROR
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem

SEGMENT = np.array([1.0, 1.0])


class PolynomialBasis:
    """Every monomial of phi(x) = (x1, x2, sin x3, 1 - cos x3) of total degree <= ``degree``."""

    def __init__(self, degree: int) -> None:
        if degree < 1:
            raise SystemExit(f"--degree must be >= 1, got {degree}")
        self.exponents = np.array([e for e in itertools.product(range(degree + 1), repeat=4) if sum(e) <= degree])

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """Features (N, F) of states (N, 3)."""
        phi = np.column_stack([states[:, 0], states[:, 1], np.sin(states[:, 2]), 1.0 - np.cos(states[:, 2])])
        return np.prod(phi[:, None, :] ** self.exponents[None, :, :], axis=2)


def segment_rows(states: np.ndarray) -> np.ndarray:
    return np.tile(SEGMENT, (states.shape[0], 1))


def lstd(operator: BellmanOperator, basis: PolynomialBasis, states: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """theta of the policy that waits ``taus`` (N,) [s] at ``states`` (N, 3), by LSTD on ``basis``."""
    successors: list[np.ndarray] = []

    def recorder(features: np.ndarray) -> np.ndarray:  # q_values hands the successors over in row order
        successors.append(features[:, :3].copy())
        return np.zeros(features.shape[0])

    count = states.shape[0]
    # With V = 0 and no floor (-inf), Q is the expected running cost plus S.
    cost = operator.q_values(states, segment_rows(states), taus[:, None], recorder, np.full(count, -np.inf))[0][:, 0]
    _nodes, weights = operator.expectation_rule
    next_features = np.einsum("nmf,m->nf", basis(np.concatenate(successors)).reshape(count, weights.size, -1), weights)
    discount = operator.discount(taus)
    features = basis(states)
    return np.linalg.solve(features.T @ (features - discount[:, None] * next_features), features.T @ cost)


def sample_states(rng: np.random.Generator, count: int, shares: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    half = boxes[rng.choice(boxes.size, size=count, p=shares)]
    return np.column_stack([rng.uniform(-1.0, 1.0, (count, 2)) * half[:, None],
                            rng.uniform(-1.0, 1.0, count) * np.minimum(half, math.pi)])


def closed_loop(problem: ProblemConfig, tau_max, interval, episodes: int) -> ro.ClosedLoopResult:
    return ro.segment_closed_loop(problem, tau_max, SEGMENT, interval, episodes=episodes, seed=0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sampling-cost", type=float, default=0.001)
    parser.add_argument("--period", type=float, default=0.15, help="policy 0 [s]")
    parser.add_argument("--degree", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--batch", type=int, default=8192)
    parser.add_argument("--mixture", default="0.5,0.5", help="shares of the boxes")
    parser.add_argument("--boxes", default="0.15,0.6", help="half widths (m for x1, x2; rad for x3)")
    parser.add_argument("--baselines", default="0.1,0.15,0.2,0.3,0.4", help="periodic policies [s]")
    parser.add_argument("--grid", default="", help="nodes of a grid optimum to compare with, e.g. 37,37,36")
    parser.add_argument("--grid-box", type=float, default=4.0, help="its (x1, x2) half width [m]")
    parser.add_argument("--grid-position-scale", type=float, default=0.3, help="its sinh warp scale [m]")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write the records here")
    args = parser.parse_args(argv)
    shares = np.array([float(v) for v in args.mixture.split(",")])
    boxes = np.array([float(v) for v in args.boxes.split(",")])
    if shares.size != boxes.size or (shares < 0).any() or shares.sum() <= 0 or (boxes <= 0).any():
        raise SystemExit(f"--mixture {args.mixture!r} and --boxes {args.boxes!r}: one share >= 0 per box > 0")
    problem = load_problem("tradeoff", ["domain.x_half_width=4.0", f"cost.sampling_cost={args.sampling_cost}"])
    tau_max = build_tau_max(problem)
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    basis = PolynomialBasis(args.degree)
    rng = np.random.default_rng(args.seed)
    probe = np.array([[0.0, 0.0, 0.0], CASE_STUDY_INITIAL_ERROR])
    records: dict = {"arguments": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                     "basis_functions": int(basis.exponents.shape[0]), "baselines": {}, "iterations": []}

    periods = sorted({float(v) for v in args.baselines.split(",")} | {args.period})
    baselines = {period: closed_loop(problem, tau_max, ro.constant_intervals(period), args.episodes) for period in periods}
    for period, run in baselines.items():
        records["baselines"][str(period)] = {"J": float(run.cost.mean()), "ci95": ro.ci95_half_width(run.cost),
                                             "tx_per_s": float(run.transmission_rate.mean())}
        print(f"periodic {period:g} s: J {run.cost.mean():.4f} +- {ro.ci95_half_width(run.cost):.4f}, "
              f"{run.transmission_rate.mean():.2f} tx/s", flush=True)
    best = min(baselines, key=lambda period: float(baselines[period].cost.mean()))
    optimum = None
    if args.grid:
        spec = ro.GridSpec(shape=tuple(int(v) for v in args.grid.split(",")), half_width=args.grid_box,
                           position_scale=args.grid_position_scale, heading_scale=2.0)
        solution = ro.solve(problem, tau_max, SEGMENT, spec)
        grid_policy = ro.GridPolicy(problem=problem, tau_max=tau_max, solution=solution)
        optimum = closed_loop(problem, tau_max, lambda x: grid_policy.intervals(x, segment_rows(x))[0], args.episodes)
        ratio = np.percentile(optimum.tau_ratio, [10, 50, 90])
        records["grid_optimum"] = {"shape": list(spec.shape), "box": args.grid_box, "solve_s": round(solution.wall_time, 1),
                                   "J": float(optimum.cost.mean()), "ci95": ro.ci95_half_width(optimum.cost),
                                   "tx_per_s": float(optimum.transmission_rate.mean()),
                                   "tau_over_tau_max_p10_50_90": ratio.round(3).tolist()}
        print(f"grid optimum {spec.shape} on a {args.grid_box:g} m box ({solution.wall_time:.0f} s): J "
              f"{optimum.cost.mean():.4f} +- {ro.ci95_half_width(optimum.cost):.4f}, "
              f"{optimum.transmission_rate.mean():.2f} tx/s, tau/tau_max p10/50/90 {'/'.join(f'{r:.2f}' for r in ratio)}",
              flush=True)

    started = time.perf_counter()
    states = sample_states(rng, args.batch, shares / shares.sum(), boxes)
    theta = lstd(operator, basis, states, np.full(args.batch, args.period))
    value = lambda features: basis(np.asarray(features)[:, :3]) @ theta  # noqa: E731
    print(f"{basis.exponents.shape[0]} basis functions; LSTD of periodic {args.period:g} s: V(0) {value(probe)[0]:.4f}, "
          f"V(x0) {value(probe)[1]:.4f} (its closed loop from x0: {baselines[args.period].cost.mean():.4f})", flush=True)
    for iteration in range(1, args.iterations + 1):
        states = sample_states(rng, args.batch, shares / shares.sum(), boxes)
        taus = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value).intervals(states, segment_rows(states))[0]
        theta = lstd(operator, basis, states, taus)
        policy = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value)
        run = closed_loop(problem, tau_max, lambda x: policy.intervals(x, segment_rows(x))[0], args.episodes)
        paired = run.cost - baselines[best].cost
        ratio = np.percentile(run.tau_ratio, [10, 50, 90])
        record = {"iteration": iteration, "wall_s": round(time.perf_counter() - started, 1),
                  "V0": float(value(probe)[0]), "V_x0": float(value(probe)[1]), "J": float(run.cost.mean()),
                  "ci95": ro.ci95_half_width(run.cost), "tx_per_s": float(run.transmission_rate.mean()),
                  "tau_over_tau_max_p10_50_90": ratio.round(3).tolist(), "best_periodic": best,
                  "minus_best_periodic": float(paired.mean()), "minus_best_periodic_ci95": ro.ci95_half_width(paired)}
        versus = ""
        if optimum is not None:
            excess = run.cost - optimum.cost
            record["minus_optimum"], record["minus_optimum_ci95"] = float(excess.mean()), ro.ci95_half_width(excess)
            versus = f"; minus the grid optimum {excess.mean():+.4f} +- {ro.ci95_half_width(excess):.4f}"
        records["iterations"].append(record)
        print(f"iteration {iteration} ({record['wall_s']:.0f} s): V(0) {record['V0']:.4f}, V(x0) {record['V_x0']:.4f}; "
              f"closed loop J {record['J']:.4f} +- {record['ci95']:.4f}, {record['tx_per_s']:.2f} tx/s, tau/tau_max "
              f"p10/50/90 {'/'.join(f'{r:.2f}' for r in ratio)}; minus periodic {best:g} s: "
              f"{record['minus_best_periodic']:+.4f} +- {record['minus_best_periodic_ci95']:.4f}{versus}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(records, indent=1) + "\n")


if __name__ == "__main__":
    main()
