"""Fitted value iteration with the quadratic-residual approximator on `tradeoff` (docs/vi_tradeoff.md item 8).

Not product code: the experiment behind item 8, on core APIs only, so that its numbers can be
re-run. w_hat = (1, 1) fixed, `tradeoff` with domain.x_half_width = 4 m, torch at one thread.

1. Stage 0: fitted evaluation of the tau_max policy for the quadratic alone (the residual's
   output weights start at zero): ``--evaluation-steps`` steps, each a fresh batch, targets
   Q(x, tau_max; V), solved exactly by QuadraticResidualApproximator.fit_quadratic.
2. Fitted value iteration: ``--steps`` steps, each a fresh batch of ``--batch`` states, targets
   (M V)(x) by BellmanOperator with the TrainingConfig default settings (10 grid taus, one
   golden refinement of 8 iterations), one fit_step (``steps_per_fit`` Adam steps on every
   parameter) per step, lr / (1 + i / ``--step-decay``).
3. Closed loop against the grid optimum on the segment model, common random numbers
   (core.dp.reference_optimum.closed_loop_comparison, from (0, 0.5, 0), 120 s), and the Bellman
   residual on the optimum's own closed-loop states.

States are drawn from a three-part mixture (``--mixture``): a fraction within ``--near`` (m,
rad) of the origin, a fraction within ``--mid`` (m, rad), the rest anywhere on the 4 m box with
any heading.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import types
from pathlib import Path

import numpy as np
import torch

from selftrig_ros.core.dp import reference_optimum as ro
from selftrig_ros.core.dp.approximators import make_approximator
from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem
from selftrig_ros.core.dp.value_iteration import tau_max_policy_targets

SEGMENT = np.array([1.0, 1.0])


def pair(text: str) -> tuple[float, float]:
    first, second = (float(v) for v in text.split(","))
    return first, second


def sample(rng, count, mixture, near, mid, box):
    part = rng.choice(3, size=count, p=np.asarray(mixture) / sum(mixture))
    half = np.select([part == 0, part == 1], [near[0], mid[0]], box)
    heading = np.select([part == 0, part == 1], [near[1], mid[1]], math.pi)
    x12 = rng.uniform(-1.0, 1.0, (count, 2)) * half[:, None]
    x3 = rng.uniform(-1.0, 1.0, count) * heading
    return np.column_stack([x12, x3, np.tile(SEGMENT, (count, 1))])


def grid_reference(problem, tau_max, shape, cache: Path | None):
    spec = ro.GridSpec(shape=shape, half_width=problem.domain.x_half_width, position_scale=0.3, heading_scale=2.0)
    if cache is not None and cache.exists():
        stored = np.load(cache)
        if tuple(int(v) for v in stored["shape"]) != shape:
            raise SystemExit(f"{cache} holds grid {tuple(stored['shape'])}, not {shape}")
        values, wall = stored["values"], float("nan")
    else:
        solution = ro.solve(problem, tau_max, SEGMENT, spec)
        values, wall = solution.value_fn.values, solution.wall_time
        if cache is not None:
            np.savez(cache, values=values, shape=np.array(shape))
    value_fn = ro.GridValueFunction(spec, values)
    bound = float(BellmanOperator(problem=problem, tau_max=tau_max).bounds(SEGMENT[None])[1][0])
    return types.SimpleNamespace(value_fn=value_fn, w_hat=SEGMENT, tau_max_value=bound,
                                 settings=ro.REFERENCE_SETTINGS), wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--evaluation-steps", type=int, default=150)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--step-decay", type=float, default=150.0)
    parser.add_argument("--mixture", default="0.7,0.2,0.1")
    parser.add_argument("--near", type=pair, default=(0.4, 0.4))
    parser.add_argument("--mid", type=pair, default=(1.5, 1.5))
    parser.add_argument("--evaluation-mixture", default="0.6,0.25,0.15")
    parser.add_argument("--evaluation-near", type=pair, default=(0.6, 0.6))
    parser.add_argument("--approximator", default='{"kind": "quadratic_residual", "hidden": 64, "window_radius": 1.2, '
                                                  '"window_heading": 1.2, "relative_scale": 2.0, "lr": 3e-3, '
                                                  '"steps_per_fit": 100}')
    parser.add_argument("--grid", default="37,37,36")
    parser.add_argument("--grid-cache", type=Path, default=None, help="npz of the grid optimum's node values")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--save", type=Path, default=None, help="write the trained state_dict and config here (.pt)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    problem = load_problem("tradeoff", ["domain.x_half_width=4.0"])
    tau_max = build_tau_max(problem)
    box = problem.domain.x_half_width
    mixture = [float(v) for v in args.mixture.split(",")]
    evaluation_mixture = [float(v) for v in args.evaluation_mixture.split(",")]
    operator = BellmanOperator(problem=problem, tau_max=tau_max,
                               settings=BellmanSettings(tau_grid=10, refine_starts=1, golden_iterations=8))
    floor = float(operator.value_lower_bound(SEGMENT[None])[0])
    rng = np.random.default_rng(args.seed)
    approximator = make_approximator(json.loads(args.approximator), domain=problem.domain, rng=rng)
    value = types.SimpleNamespace(predict=lambda f: floor + approximator.predict(f))
    probe = np.array([[0.0, 0.0, 0.0, 1.0, 1.0], [0.0, 0.5, 0.0, 1.0, 1.0]])

    started = time.perf_counter()
    for _ in range(args.evaluation_steps):
        batch = sample(rng, args.batch, evaluation_mixture, args.evaluation_near, args.mid, box)
        approximator.fit_quadratic(batch, tau_max_policy_targets(operator, batch, value) - floor)
    print(f"stage 0: {args.evaluation_steps} tau_max evaluation steps, {time.perf_counter() - started:.0f} s, "
          f"V(0) {value.predict(probe)[0]:.4f}, V(0, 0.5, 0) {value.predict(probe)[1]:.4f}", flush=True)
    for step in range(args.steps):
        approximator.set_step_scale(1.0 / (1.0 + step / args.step_decay))
        batch = sample(rng, args.batch, mixture, args.near, args.mid, box)
        backup = operator(batch[:, :3], batch[:, 3:], value.predict)
        loss = approximator.fit_step(batch, backup.value - floor)
        if (step + 1) % 25 == 0:
            print(f"step {step + 1}: {time.perf_counter() - started:.0f} s, loss {loss:.2e}, "
                  f"V(0) {value.predict(probe)[0]:.4f}, V(0, 0.5, 0) {value.predict(probe)[1]:.4f}", flush=True)
    wall = time.perf_counter() - started
    print(f"training wall time {wall:.0f} s (one thread)", flush=True)
    if args.save is not None:
        torch.save({"config": approximator.config(), "state_dict": approximator.state_dict()}, args.save)

    reference, solve_wall = grid_reference(problem, tau_max, tuple(int(v) for v in args.grid.split(",")),
                                           args.grid_cache)
    if math.isfinite(solve_wall):
        print(f"grid optimum {args.grid} solved in {solve_wall:.0f} s", flush=True)
    optimum_policy = ro.GridPolicy(problem=problem, tau_max=tau_max, solution=reference)
    visited: list[np.ndarray] = []
    rows = lambda x: np.tile(SEGMENT, (x.shape[0], 1))  # noqa: E731
    ro.segment_closed_loop(problem, tau_max, SEGMENT, lambda x: optimum_policy.intervals(x, rows(x))[0],
                           episodes=20, horizon=60.0, seed=1, visited=visited)
    states = np.concatenate(visited[5:])
    features = np.column_stack([states, rows(states)])
    reference_operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=ro.REFERENCE_SETTINGS)
    residual = reference_operator(states, rows(states), value.predict).value - value.predict(features)
    relative = (value.predict(features) - reference.value_fn(states)) / reference.value_fn(states)
    p10, p50, p90 = np.percentile(residual, [10, 50, 90])
    print(f"{states.shape[0]} states of the optimum's closed loop: V / V*_grid - 1 median {100 * np.median(relative):+.2f}%, "
          f"M V - V p10/50/90 {p10:+.4f}/{p50:+.4f}/{p90:+.4f}", flush=True)
    adp = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict)
    report = ro.closed_loop_comparison(problem, tau_max, reference,
                                       {"quadratic_residual": lambda x: adp.intervals(x, rows(x))[0]},
                                       episodes=args.episodes, seed=0)
    for name, run in [("optimum", report["optimum"]), *report["policies"].items()]:
        tau = run["tau_over_tau_max"]
        excess = (f", excess {100 * run['excess_over_optimum']:+.2f} +- {100 * run['excess_ci95']:.2f} %"
                  if name != "optimum" else "")
        print(f"{name}: J {run['cost_mean']:.4f} +- {run['cost_ci95']:.4f}{excess}, "
              f"{run['transmissions_per_second']:.2f} tx/s, tau/tau_max p10/50/90 "
              f"{tau['p10']:.2f}/{tau['p50']:.2f}/{tau['p90']:.2f}", flush=True)


if __name__ == "__main__":
    main()
