"""A bank member near the loop, the grid optimum's value far from it: the prototype behind README's
"Far from the loop".

Not product code: the measurement that motivates a member kind made of a near-field approximator
and a grid far field, on core APIs only, so that its numbers can be re-run. For one sampling cost
on the segment model (core.dp.reference_optimum, w_hat = (1, 1)):

* the grid optimum (``--grid``, sinh-warped as `selftrig optimum`'s default) is solved;
* the blend value is V(x) = g(x) V_member(x) + (1 - g(x)) (V_grid(x) + c), with V_member the
  bank's member at that S (``--member``, its lower-bound floor included), g a C^2 flat-top window
  (1 for d <= ``--inner``, 0 for d >= 1, d^2 = (x1^2 + x2^2 + 2 (1 - cos x3)) / ``--radius``^2) and
  c the mean of V_member - V_grid over the band 0 < g < 1 (the grid's level differs near the
  origin, where it is coarse);
* the bank at S, the grid optimum, the blend and periodic ``--period`` run in closed loop from
  each ``--starts`` entry, on common random numbers; differences are paired against the grid.

    python scripts/far_field_blend.py --sampling-cost 0.001 --member 0 --period 0.16
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from selftrig_ros.core.dp.reference_optimum import GridSpec, constant_intervals, segment_closed_loop, solve
from selftrig_ros.core.models import limit_torch_threads, load_value_network
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem

SEGMENT = np.array([1.0, 1.0])


def flat_top_window(features: np.ndarray, radius: float, inner: float) -> np.ndarray:
    """g (N,) of the module docstring: 1 inside ``inner`` (a fraction of ``radius``), 0 beyond ``radius``, C^2."""
    d = np.sqrt((features[:, 0] ** 2 + features[:, 1] ** 2 + 2.0 * (1.0 - np.cos(features[:, 2])))) / radius
    s = np.clip((d - inner) / (1.0 - inner), 0.0, 1.0)
    return 1.0 - s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="tradeoff")
    parser.add_argument("--model", type=Path, default=Path("models/value_net_tradeoff_s.pt"))
    parser.add_argument("--sampling-cost", type=float, default=0.001)
    parser.add_argument("--member", type=int, default=0, help="index of the bank member used near the loop")
    parser.add_argument("--period", type=float, default=0.16, help="the periodic policy compared [s]")
    parser.add_argument("--radius", type=float, default=1.0, help="outer radius of the window [m, rad]")
    parser.add_argument("--inner", type=float, default=0.35, help="flat top of the window, a fraction of the radius")
    parser.add_argument("--grid", default="25,25,24")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--horizon", type=float, default=120.0)
    parser.add_argument("--starts", default="0,0.5,0;1,0,0;0,2,0;0,0,1.5;3,0,0")
    args = parser.parse_args()
    limit_torch_threads()

    base = load_problem(args.config, [])
    problem = dataclasses.replace(base, cost=dataclasses.replace(base.cost, sampling_cost=args.sampling_cost))
    tau_max = build_tau_max(problem)
    bank, _card = load_value_network(args.model, problem, tau_max)
    member = bank.inner.members[args.member]
    origin = np.array([[0.0, 0.0, 0.0, *SEGMENT]])
    floor = float(bank.predict(origin)[0] - member.predict(origin)[0])  # S V_lb: a constant at one w_hat
    spec = GridSpec(shape=tuple(int(n) for n in args.grid.split(",")), half_width=4.0, position_scale=0.3,
                    heading_scale=2.0)
    grid = solve(problem, tau_max, SEGMENT, spec, 1e-3).value_fn

    rng = np.random.default_rng(0)
    band = np.column_stack([rng.uniform(-args.radius, args.radius, (20000, 3)), np.tile(SEGMENT, (20000, 1))])
    weight = flat_top_window(band, args.radius, args.inner)
    band = band[(weight > 0.0) & (weight < 1.0)]
    mismatch = floor + member.predict(band) - grid(band)
    offset = float(np.mean(mismatch))
    print(f"S = {args.sampling_cost:g}, member {args.member} ({type(member).__name__}): V_member - V_grid over the "
          f"band: mean {offset:.4f}, std {float(np.std(mismatch)):.4f}")

    def blend(features: np.ndarray) -> np.ndarray:
        g = flat_top_window(features, args.radius, args.inner)
        return g * (floor + member.predict(features)) + (1.0 - g) * (grid(features) + offset)

    def greedy(value_fn):
        policy = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value_fn)
        return lambda x: policy.intervals(x, np.tile(SEGMENT, (x.shape[0], 1)))[0]

    rules = {"bank": greedy(bank.predict), "grid": greedy(grid), "blend": greedy(blend),
             f"periodic_{args.period:g}": constant_intervals(args.period)}
    for start in args.starts.split(";"):
        x0 = tuple(float(v) for v in start.split(","))
        runs = {name: segment_closed_loop(problem, tau_max, SEGMENT, rule, initial_error=x0, episodes=args.episodes,
                                          horizon=args.horizon) for name, rule in rules.items()}
        reference = runs["grid"].cost
        cells = []
        for name, run in runs.items():
            paired = run.cost - reference
            half = 1.96 * float(np.std(paired, ddof=1)) / np.sqrt(paired.size)
            cells.append(f"{name} {np.mean(run.cost):.4f} ({np.mean(paired):+.4f} +- {half:.4f}, "
                         f"{np.mean(run.transmission_rate):.2f} tx/s)")
        print(f"x(0) = {x0}: " + "; ".join(cells), flush=True)


if __name__ == "__main__":
    main()
