"""`selftrig optimum`: grid value-iteration reference optimum of one segment and the policies' excess cost."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from selftrig_ros.cli.options import (FINITE, GRID_SHAPE, POSITIVE_VALUES, REFERENCE_PAIR, Bounded, NumberList,
                                      add_problem_arguments, problem_from_args)
from selftrig_ros.core.paths import VALUE_NET_FILE


def register(subparsers) -> None:
    parser = subparsers.add_parser("optimum", help="grid reference optimum of a segment and policy suboptimality",
                                   description="Policy iteration on a (x1, x2, x3) grid for one constant reference; "
                                               "the excess cost of the tau_max and ADP policies at reported states "
                                               "(exact policy evaluation on the grid) and in closed loop (the "
                                               "segment model simulated on common random numbers).")
    parser.add_argument("--segment", type=REFERENCE_PAIR, default="1,1", help="transmitted reference V,W of the segment (default: 1,1)")
    parser.add_argument("--model", type=Path, default=None, help=f"value network (default: models/{VALUE_NET_FILE})")
    parser.add_argument("--grid", type=GRID_SHAPE, default="25,25,24", help="nodes along x1,x2,x3 (default: 25,25,24)")
    parser.add_argument("--box", type=Bounded(float, low=0.0, high=1e3, strict=True), default=4.0, help="half width of the x1, x2 box [m] (default: 4)")
    parser.add_argument("--position-scale", type=Bounded(float, low=0.0, high=1e3, strict=True), default=0.3,
                        help="x1, x2 nodes uniform in asinh(x / S) [m]; 0 = uniform (default: 0.3)")
    parser.add_argument("--heading-scale", type=Bounded(float, low=0.0, high=1e3, strict=True), default=2.0,
                        help="x3 nodes pi sinh(a u) / sinh(a), u uniform; 0 = uniform (default: 2)")
    parser.add_argument("--refine", type=NumberList(Bounded(float, low=1.0, high=100.0)), default=None,
                        help="spacing study: comma-separated refinement factors of --grid, e.g. 1,1.5,2 (each level "
                             "warm-started from the last; the finest is the reference)")
    parser.add_argument("--tol", type=Bounded(float, low=0.0, high=1e6, strict=True), default=1e-3, help="stop when sup |M V - V| < TOL (default: 1e-3)")
    parser.add_argument("--episodes", type=Bounded(int, low=0, high=10**6), default=200,
                        help="closed-loop episodes per policy on the segment model (0 = skip; default: 200)")
    parser.add_argument("--initial-error", type=NumberList(FINITE, count=3), default="0,0.5,0", metavar="X1,X2,X3",
                        help="x(0) of every closed-loop episode [m, m, rad] (default: the case study's 0,0.5,0); "
                             "within the grid's box")
    parser.add_argument("--periods", type=POSITIVE_VALUES, default="0.2,0.3,0.4,0.5,0.6",
                        help="periods [s] of the periodic policies in the closed-loop comparison")
    parser.add_argument("--box-check", type=NumberList(Bounded(float, low=0.0, high=1e3, strict=True)), default=None,
                        help="comma-separated smaller box half widths solved at the same spacing (sensitivity)")
    parser.add_argument("--margins", action="store_true",
                        help="decision margins on the optimum's closed loop (core.dp.reference_optimum.decision_margins: "
                             "Q*(tau_min) - min Q* and the rise of Q* at tau* +- 0.05/0.1/0.2 tau_max, the accuracy "
                             "a value network's decisions need)")
    parser.add_argument("--json", type=Path, default=None, help="write the full report here")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from selftrig_ros.core.dp import reference_optimum as ro
    from selftrig_ros.core.errors import ConfigError
    from selftrig_ros.core.models import limit_torch_threads, load_value_network_if_present
    from selftrig_ros.core.policies import AdpPolicy
    from selftrig_ros.core.problem import build_tau_max

    problem = problem_from_args(args)
    limit_torch_threads()
    segment, shape, periods = np.asarray(args.segment), args.grid, args.periods
    if args.episodes < 0 or args.episodes == 1:
        raise ConfigError(f"--episodes must be 0 (skip) or >= 2, got {args.episodes}")
    spec = ro.GridSpec(shape=shape, half_width=args.box, position_scale=args.position_scale,
                       heading_scale=args.heading_scale)
    initial_error = np.asarray(args.initial_error, dtype=np.float64)
    if np.max(np.abs(initial_error[:2])) > spec.half_width:
        raise ConfigError(f"--initial-error {','.join(f'{v:g}' for v in initial_error)} lies outside the grid's box "
                          f"|x1|, |x2| <= {spec.half_width:g} m (--box)")
    tau_max = build_tau_max(problem)
    value, model_path = load_value_network_if_present(args.model, problem, tau_max)
    value_net = None if value is None else value.predict
    states = ro.segment_states()

    spacing = None
    if args.refine:
        factors = list(args.refine)
        spacing, solution = ro.spacing_study(problem, tau_max, segment, spec, factors, states, tol=args.tol,
                                             episodes=max(args.episodes, 2), progress=lambda text: print(text, flush=True))
        spec = solution.grid_spec
    else:
        with tqdm(desc="backups", unit="backup") as bar:
            def progress(iteration: int, residual: float) -> None:
                bar.update(1)
                bar.set_postfix(residual=f"{residual:.3g}")

            solution = ro.solve(problem, tau_max, segment, spec, args.tol, progress=progress)
    report = ro.compare_to_reference(problem, tau_max, value_net, solution, states, tol=args.tol)
    report["solver"] = {
        "grid": list(spec.shape), "box_half_width": spec.half_width, "spacing": list(spec.spacing),
        "largest_spacing": list(spec.largest_spacing), "position_scale": spec.position_scale,
        "heading_scale": spec.heading_scale,
        "method": solution.method, "iterations": solution.iterations, "residual": solution.residual,
        "residual_history": solution.residual_history, "converged": solution.converged, "tol": args.tol,
        "clipped_fraction": solution.clipped_fraction, "wall_time_s": solution.wall_time,
        "minimiser_miss_history": solution.extra["minimiser_miss_history"],
        "settings": dataclasses.asdict(solution.settings),
    }
    report["problem"] = problem.to_dict()
    report["model"] = model_path if value_net is not None else None
    report["spacing_study"] = spacing
    if args.episodes:
        bound = solution.tau_max_value
        rules = {"tau_max": ro.constant_intervals(bound)}
        rules |= {f"periodic_{period:g}": ro.constant_intervals(period) for period in periods}
        if value_net is not None:
            adp = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value_net)
            rules["adp"] = lambda x: adp.intervals(x, np.tile(segment, (x.shape[0], 1)))[0]
        report["closed_loop"] = ro.closed_loop_comparison(problem, tau_max, solution, rules, episodes=args.episodes,
                                                          initial_error=initial_error)
    if args.margins:
        report["decision_margins"] = ro.decision_margins(problem, tau_max, solution)
    if args.box_check:
        widths = list(args.box_check) + [spec.half_width]
        report["box_sensitivity"] = ro.box_sensitivity(problem, tau_max, segment, spec, widths, states, args.tol)

    print(f"segment w_hat = ({segment[0]:g}, {segment[1]:g}), tau_max = {solution.tau_max_value:.4f} s")
    print(f"grid {spec.shape} over |x1|,|x2| <= {spec.half_width:g} m (spacing {spec.spacing[0]:.3f} m, "
          f"{spec.spacing[2]:.3f} rad); {solution.method}: {solution.iterations} backups, residual "
          f"{solution.residual:.2e} ({'converged' if solution.converged else 'NOT converged'}), "
          f"{solution.wall_time:.1f} s; successors clipped to the box: {100 * solution.clipped_fraction:.3f} %")
    print(f"optimum at the {len(states)} reported states: V* in [{min(report['optimum']['value']):.2f}, "
          f"{max(report['optimum']['value']):.2f}], tau*/tau_max in [{min(report['optimum']['tau']) / solution.tau_max_value:.3f}, "
          f"{max(report['optimum']['tau']) / solution.tau_max_value:.3f}]")
    print(f"{'policy':<8} {'excess mean %':>14} {'excess max %':>13} {'all nodes max %':>16} {'tau/tau_max mean':>17}")
    for name, entry in report["policies"].items():
        excess = entry["relative_excess"]
        print(f"{name:<8} {100 * excess['mean']:>14.4f} {100 * excess['max']:>13.4f} "
              f"{100 * entry['relative_excess_all_nodes']['max']:>16.4f} {entry['tau_over_tau_max']['mean']:>17.3f}")
    if value_net is None:
        print(f"network comparison skipped: {model_path}")
    else:
        gap = report["value_gap"]
        adp = report["policies"]["adp"]["relative_excess"]["max"]
        print(f"value gap |V_net - V*| / V*: mean {100 * gap['mean']:.3f} %, max {100 * gap['max']:.3f} %")
        print(f"target ADP within 3 % of the optimum (max over states): {'met' if adp <= 0.03 else 'NOT met'} "
              f"({100 * adp:.3f} %)")
    if spacing is not None:
        for level in spacing["levels"]:
            print(f"spacing study: grid {tuple(level['shape'])}, smallest spacing {level['spacing'][0]:.3f} m / "
                  f"{level['spacing'][2]:.3f} rad: mean V* at the states {np.mean(level['value']):.4f}, closed-loop "
                  f"J {level['closed_loop']['cost_mean']:.4f} +- {level['closed_loop']['cost_ci95']:.4f}")
        print(f"last refinement changed V* at the states by <= {100 * spacing['value_change']:.2f} % and the "
              f"optimum's closed-loop J by {100 * spacing['closed_loop_change']:.2f} %")
    if "closed_loop" in report:
        loop = report["closed_loop"]
        optimum = loop["optimum"]
        start = ", ".join(f"{v:g}" for v in loop["initial_error"])
        print(f"closed loop on the segment model ({loop['episodes']} episodes of {loop['horizon_s']:g} s from x(0) = "
              f"({start}), common random numbers; feed-forward input cost {optimum['feedforward_cost_mean']:.3f} of "
              f"every J):")
        print(f"{'policy':<14} {'J':>9} {'+-95%':>7} {'vs optimum %':>13} {'tx/s':>6} {'tau/tau_max p10/50/90':>22}")
        for name, entry in [("optimum", optimum | {"excess_over_optimum": 0.0, "excess_ci95": 0.0})] + \
                list(loop["policies"].items()):
            ratio = entry["tau_over_tau_max"]
            print(f"{name:<14} {entry['cost_mean']:>9.4f} {entry['cost_ci95']:>7.4f} "
                  f"{100 * entry['excess_over_optimum']:>+8.2f}+-{100 * entry['excess_ci95']:<4.2f} "
                  f"{entry['transmissions_per_second']:>6.2f} {ratio['p10']:>8.2f}/{ratio['p50']:.2f}/{ratio['p90']:.2f}")
    if "decision_margins" in report:
        margins = report["decision_margins"]

        def band(entry: dict, digits: int = 5) -> str:
            return f"{entry['p10']:.{digits}f}/{entry['p50']:.{digits}f}/{entry['p90']:.{digits}f}"

        print(f"decision margins at {margins['states']} states of the optimum's closed loop ({margins['episodes']} x "
              f"{margins['horizon_s']:g} s, |x1,x2| p50/p90 {margins['radius_m']['p50']:.2f}/"
              f"{margins['radius_m']['p90']:.2f} m, |x3| p90 {margins['heading_p90_rad']:.2f} rad; V* p50 "
              f"{margins['value']['p50']:.4g}), p10/p50/p90:")
        print(f"  Q*(tau_min) - min Q*: {band(margins['margin_tau_min'])} (S = {margins['sampling_cost']:g}; "
              f"off-node residual V* - min Q* {band(margins['off_node_residual'])})")
        for offset, rise in margins["rise"].items():
            print(f"  Q*(tau* +- {float(offset):g} tau_max) - min Q*: {band(rise, 6)}")
    if "box_sensitivity" in report:
        box = report["box_sensitivity"]
        for width, diff, clip in zip(box["half_widths"], box["max_relative_difference"], box["clipped_fraction"]):
            print(f"box {width:g} m: max |V* - V*_largest| / V* = {100 * diff:.4f} %, clipped {100 * clip:.3f} %")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0
