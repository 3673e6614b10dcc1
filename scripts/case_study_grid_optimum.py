"""The tradeoff case study with the segment models' grid optimum as a policy, beside ADP.

Not product code: the check behind README's "the case study against the optimum". ADP's value
(``--model``, default the tradeoff network) and every bound it uses are those of a segment
model, one constant reference per transmission; the best any such policy can do is the grid
optimum of the segment it is on (core.dp.reference_optimum.solve, one grid per schedule
segment). This runs the case study (core.evaluation.monte_carlo: the three segments, noisy
w_hat, the particle filter in the loop, common random numbers) for

* ``adp``: the network;
* ``grid_optimum``: greedy on the grid value of the segment nearest to the transmitted w_hat;
* ``adp_far_field``: the network inside ``--near-region`` and the grids beyond it
  (core.dp.bellman.RegionalValue, as a bank with a far field decides);
* periodic sampling at ``--periods``.

If the grid optimum is no better than ADP here, the case study's gap to periodic sampling is the
segment model's (the switches, the estimate), not the approximation's.

    python scripts/case_study_grid_optimum.py --episodes 100
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from selftrig_ros.core.dp.bellman import RegionalValue
from selftrig_ros.core.dp.grid import GridSpec
from selftrig_ros.core.dp.reference_optimum import solve
from selftrig_ros.core.evaluation.monte_carlo import evaluate
from selftrig_ros.core.evaluation.simulation import EpisodeConfig
from selftrig_ros.core.models import limit_torch_threads, load_value_network
from selftrig_ros.core.policies import AdpPolicy, make_policy
from selftrig_ros.core.problem import build_tau_max, load_problem


class NearestSegmentGrid:
    """The grid value of the schedule segment nearest to each row's transmitted reference."""

    def __init__(self, segments: np.ndarray, grids: list) -> None:
        self.segments = segments
        self.grids = grids

    def __call__(self, features: np.ndarray) -> np.ndarray:
        nearest = np.argmin(((features[:, None, 3:5] - self.segments[None]) ** 2).sum(axis=-1), axis=1)
        out = np.empty(features.shape[0])
        for index, grid in enumerate(self.grids):
            rows = nearest == index
            if rows.any():
                out[rows] = grid(features[rows])
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="tradeoff")
    parser.add_argument("--model", type=Path, default=None, help="value network (default: the problem's shipped one)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--periods", default="0.3,0.4,0.5")
    parser.add_argument("--near-region", default="0.5,1.6", help="position [m], heading [rad] half widths")
    parser.add_argument("--grid", default="25,25,24", help="nodes per axis of each segment's grid (box 4 m, warped)")
    args = parser.parse_args()
    limit_torch_threads()
    problem = load_problem(args.config)
    tau_max = build_tau_max(problem)
    network, _ = load_value_network(args.model, problem, tau_max)
    config = EpisodeConfig()
    segments = np.asarray(config.schedule.velocities, dtype=np.float64)
    spec = GridSpec(shape=tuple(int(n) for n in args.grid.split(",")), half_width=4.0, position_scale=0.3,
                    heading_scale=2.0)
    started = time.perf_counter()
    grids = [solve(problem, tau_max, segment, spec).value_fn for segment in segments]
    print(f"grids {spec.shape} at {len(segments)} segments: {time.perf_counter() - started:.0f} s")
    optimum = NearestSegmentGrid(segments, grids)
    region = tuple(float(value) for value in args.near_region.split(","))
    policies = {"adp": make_policy("adp", problem=problem, tau_max=tau_max, value_fn=network.predict),
                "grid_optimum": AdpPolicy(problem=problem, tau_max=tau_max, value_fn=optimum),
                "adp_far_field": AdpPolicy(problem=problem, tau_max=tau_max,
                                           value_fn=RegionalValue(network.predict, optimum, region))}
    for period in (float(text) for text in args.periods.split(",")):
        policies[f"periodic_{period:g}"] = make_policy("periodic", problem=problem, tau_max=tau_max, period=period)
    report = evaluate(problem=problem, policies=policies, config=config, episodes=args.episodes, seed=args.seed)
    print(report.format_table())


if __name__ == "__main__":
    main()
