"""``selftrig pareto``: the trade-off sweep against the grid optimum (core.evaluation.pareto.pareto_sweep).

On the segment model (constant reference ``--w-hat``, exact state, e_w per interval) it solves
the grid optimum at every ``--s-values`` entry, runs it and the ADP policy of ONE sampling-cost
conditioned network (``--model``, bound to each S) and the S-independent baselines (tau_max,
periodic per ``--periods``, event-triggered per ``--sigmas``) for ``--episodes`` episodes with
common random numbers, prints the points and the paired ADP - optimum differences, and writes
the JSON (``--json``), the trade-off figure (``--figure``) and tau / tau_max against S (beside it,
``<figure stem>_tau.png``, or ``--tau-figure``). ``--no-network`` sweeps the optimum and the
baselines only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selftrig_ros.cli.options import (GRID_SHAPE, POSITIVE_SECONDS, POSITIVE_VALUES, REFERENCE_PAIR, SEED, Bounded,
                                      add_problem_arguments, problem_from_args)

DEFAULT_MODEL = "value_net_tradeoff_s.pt"
"""The sampling-cost conditioned network in the models directory (core.paths.default_models_dir)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    from selftrig_ros.core.evaluation.pareto import DEFAULT_GRID, DEFAULT_S_VALUES, ParetoConfig

    defaults = ParetoConfig()
    joined = lambda values: ",".join(f"{v:g}" for v in values)  # noqa: E731
    parser = subparsers.add_parser("pareto", help="trade-off sweep over S against the grid optimum (JSON + PNGs)")
    parser.add_argument("--model", type=Path, default=None, metavar="PATH",
                        help=f"value network conditioned on S (default: <models dir>/{DEFAULT_MODEL})")
    parser.add_argument("--no-network", action="store_true", help="no ADP points: the optimum and the baselines only")
    parser.add_argument("--s-values", type=POSITIVE_VALUES, default=joined(DEFAULT_S_VALUES), metavar="LIST",
                        help=f"sampling costs S > 0, within the network's range (default {joined(DEFAULT_S_VALUES)})")
    parser.add_argument("--periods", type=POSITIVE_VALUES, default=joined(defaults.periods), metavar="LIST",
                        help=f"periodic baselines T [s] (default {joined(defaults.periods)})")
    parser.add_argument("--sigmas", type=POSITIVE_VALUES, default=joined(defaults.event_sigmas), metavar="LIST",
                        help=f"event-trigger relative thresholds sigma (default {joined(defaults.event_sigmas)})")
    parser.add_argument("--event-epsilon", type=Bounded(float, low=0.0, high=1e6), default=defaults.event_epsilon,
                        metavar="X",
                        help=f"event-trigger absolute floor (default {defaults.event_epsilon:g})")
    parser.add_argument("--episodes", type=Bounded(int, low=2, high=10**6), default=defaults.episodes, metavar="N",
                        help=f"episodes per policy, >= 2 (default {defaults.episodes})")
    parser.add_argument("--horizon", type=POSITIVE_SECONDS, default=defaults.horizon, metavar="SECONDS",
                        help=f"episode length [s] (default {defaults.horizon:g})")
    parser.add_argument("--seed", type=SEED, default=defaults.seed, metavar="N", help="seed of the e_w streams (default 0)")
    parser.add_argument("--w-hat", type=REFERENCE_PAIR, default=joined(defaults.w_hat), metavar="V,W",
                        help=f"the segment's reference v_r [m/s], w_r [rad/s] (default {joined(defaults.w_hat)})")
    parser.add_argument("--grid", type=GRID_SHAPE, default=",".join(str(n) for n in DEFAULT_GRID.shape),
                        metavar="N1,N2,N3",
                        help=f"nodes of the optimum's grid (default {','.join(str(n) for n in DEFAULT_GRID.shape)})")
    parser.add_argument("--grid-half-width", type=Bounded(float, low=0.0, high=1e3, strict=True),
                        default=DEFAULT_GRID.half_width, metavar="M",
                        help=f"half width of the grid's (x1, x2) box [m] (default {DEFAULT_GRID.half_width:g})")
    parser.add_argument("--position-scale", type=Bounded(float, low=0.0, high=1e3), default=DEFAULT_GRID.position_scale,
                        metavar="M",
                        help=f"asinh warp of x1, x2 nodes, 0 = uniform (default {DEFAULT_GRID.position_scale:g})")
    parser.add_argument("--heading-scale", type=Bounded(float, low=0.0, high=1e3), default=DEFAULT_GRID.heading_scale,
                        metavar="A",
                        help=f"sinh warp of x3 nodes, 0 = uniform (default {DEFAULT_GRID.heading_scale:g})")
    parser.add_argument("--tol", type=Bounded(float, low=0.0, high=1e6, strict=True), default=defaults.tol, metavar="X",
                        help=f"stopping tolerance of each grid solve (default {defaults.tol:g})")
    parser.add_argument("--case-study-episodes", type=Bounded(int, low=0, high=10**6), default=0, metavar="N",
                        help="also run the particle-filter case study with N episodes per policy (default 0: skip)")
    parser.add_argument("--json", type=Path, default=Path("pareto.json"), metavar="FILE",
                        help="the sweep as JSON (default pareto.json)")
    parser.add_argument("--figure", type=Path, default=Path("pareto.png"), metavar="PNG",
                        help="trade-off figure (default pareto.png)")
    parser.add_argument("--tau-figure", type=Path, default=None, metavar="PNG",
                        help="tau / tau_max against S (default: <figure stem>_tau.png beside --figure)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    add_problem_arguments(parser, default="tradeoff")  # the sweep replaces cost.sampling_cost by each S
    parser.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from selftrig_ros.core.evaluation.pareto import ParetoConfig
    from selftrig_ros.core.dp.grid import GridSpec

    grid = GridSpec(shape=args.grid, half_width=args.grid_half_width, position_scale=args.position_scale,
                    heading_scale=args.heading_scale)
    return ParetoConfig(s_values=args.s_values, periods=args.periods, event_sigmas=args.sigmas,
                        event_epsilon=args.event_epsilon, episodes=args.episodes, horizon=args.horizon, seed=args.seed,
                        w_hat=args.w_hat, grid=grid, tol=args.tol, case_study_episodes=args.case_study_episodes)


def _row(label: str, rate, tracking, total) -> str:
    cost = "" if total is None else f"{total.mean:>11.3f} ± {total.half_width:<8.3f}"
    return (f"{label:<20} {rate.mean:>8.3f} ± {rate.half_width:<7.3f} {tracking.mean:>9.3f} ± "
            f"{tracking.half_width:<7.3f} {cost}")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from selftrig_ros import plots
    from selftrig_ros.core.models import limit_torch_threads, load_value_network
    from selftrig_ros.core.paths import default_models_dir
    from selftrig_ros.core.evaluation.pareto import check_network, pareto_sweep, sweep_units
    from selftrig_ros.core.problem import build_tau_max

    problem = problem_from_args(args)
    config = _config(args)
    limit_torch_threads()
    tau_max = build_tau_max(problem)
    network, model_path = None, None
    if not args.no_network:
        model_path = args.model if args.model is not None else default_models_dir() / DEFAULT_MODEL
        network, _card = load_value_network(model_path, problem, tau_max, ignore={"problem.cost.sampling_cost"})
        check_network(network, config.s_values)
    tau_figure = args.tau_figure if args.tau_figure is not None else \
        args.figure.with_name(f"{args.figure.stem}_tau{args.figure.suffix or '.png'}")
    bar = tqdm(total=sweep_units(config, network is not None), desc="pareto", unit="step", disable=args.no_progress)

    def progress(text: str) -> None:
        bar.set_postfix_str(text)
        bar.update(1)

    try:
        result = pareto_sweep(problem=problem, tau_max=tau_max, config=config, network=network, progress=progress)
    finally:
        bar.close()

    print(f"segment w_hat = {config.w_hat}, tau_max = {result.tau_max_value:.3f} s, {config.episodes} episodes of "
          f"{config.horizon:g} s; mean ± 95% CI")
    print(f"{'policy':<20} {'tx/s':>18} {'tracking cost':>19} {'J at own S':>22}")
    for point in result.points:
        own = point.total_cost[0] if point.family in ("optimum", "adp") else None
        print(_row(point.label, point.transmission_rate, point.tracking_cost, own))
    print("per S: J of the optimum, ADP - optimum (paired), best baseline and optimum - it (paired)")
    paired = {entry["sampling_cost"]: entry for entry in result.paired}
    for gap in result.optimum_gap:
        s = gap["sampling_cost"]
        optimum = result.point(f"optimum_S={s:g}").total_cost[0]
        line = f"  S={s:<8g} J* {optimum.mean:10.3f} ± {optimum.half_width:<8.3f}"
        if s in paired:
            d = paired[s]["total_cost"]
            line += f" adp - opt {d['mean']:+9.3f} ± {d['ci95_half_width']:<8.3f}"
        d = gap["total_cost"]
        line += f" best baseline {gap['best_baseline']}: opt - it {d['mean']:+9.3f} ± {d['ci95_half_width']:.3f}"
        print(line)
    figure = plots.plot_pareto(result, path=args.figure)
    tau_png = plots.plot_pareto_tau(result, path=tau_figure)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    document = result.to_dict() | {"network_path": None if model_path is None else str(model_path),
                                   "problem": problem.to_dict(), "tau_max": tau_max.describe()}
    args.json.write_text(json.dumps(document, indent=2, allow_nan=False, default=str) + "\n")
    for path in (args.json, figure, tau_png):
        print(f"wrote {path}")
    return 0
