"""`selftrig optimum`: grid value-iteration reference optimum of one segment and the policies' excess cost."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from selftrig_ros.cli.options import add_problem_arguments, problem_from_args
from selftrig_ros.core.paths import VALUE_NET_FILE


def _floats(text: str, count: int, name: str) -> tuple:
    parts = text.split(",")
    if len(parts) != count:
        raise ValueError(f"--{name} needs {count} comma-separated values, got {text!r}")
    return tuple(float(p) for p in parts)


def register(subparsers) -> None:
    parser = subparsers.add_parser("optimum", help="grid reference optimum of a segment and policy suboptimality",
                                   description="Value iteration on a fine (x1, x2, x3) grid for one constant reference, "
                                               "then the relative excess cost of the tau_max and ADP policies.")
    parser.add_argument("--segment", default="1,1", help="transmitted reference V,W of the segment (default: 1,1)")
    parser.add_argument("--model", type=Path, default=None, help=f"value network (default: models/{VALUE_NET_FILE})")
    parser.add_argument("--grid", default="41,41,32", help="nodes along x1,x2,x3 (default: 41,41,32)")
    parser.add_argument("--box", type=float, default=8.0, help="half width of the x1, x2 box [m] (default: 8)")
    parser.add_argument("--tol", type=float, default=1e-3, help="stop when sup |M V - V| < TOL (default: 1e-3)")
    parser.add_argument("--box-check", default=None,
                        help="comma-separated smaller box half widths solved at the same spacing (sensitivity)")
    parser.add_argument("--json", type=Path, default=None, help="write the full report here")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from selftrig_ros.core import reference_optimum as ro
    from selftrig_ros.core.models import limit_torch_threads, load_value_network_if_present
    from selftrig_ros.core.problem import build_tau_max

    problem = problem_from_args(args)
    limit_torch_threads()
    segment = np.asarray(_floats(args.segment, 2, "segment"))
    shape = tuple(int(v) for v in _floats(args.grid, 3, "grid"))
    spec = ro.GridSpec(shape=shape, half_width=args.box)
    tau_max = build_tau_max(problem)
    value, model_path = load_value_network_if_present(args.model, problem, tau_max)
    value_net = None if value is None else value.predict

    with tqdm(desc="backups", unit="backup") as bar:
        def progress(iteration: int, residual: float) -> None:
            bar.update(1)
            bar.set_postfix(residual=f"{residual:.3g}")

        solution = ro.solve(problem, tau_max, segment, spec, args.tol, progress=progress)
    states = ro.segment_states()
    report = ro.compare_to_reference(problem, tau_max, value_net, solution, states, tol=args.tol)
    report["solver"] = {
        "grid": list(spec.shape), "box_half_width": spec.half_width, "spacing": list(spec.spacing),
        "method": solution.method, "iterations": solution.iterations, "residual": solution.residual,
        "residual_history": solution.residual_history, "converged": solution.converged, "tol": args.tol,
        "clipped_fraction": solution.clipped_fraction, "wall_time_s": solution.wall_time,
        "minimiser_miss_history": solution.extra["minimiser_miss_history"],
        "settings": dataclasses.asdict(solution.settings),
    }
    report["model"] = model_path if value_net is not None else None
    if args.box_check:
        widths = [float(w) for w in args.box_check.split(",")] + [spec.half_width]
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
    if "box_sensitivity" in report:
        box = report["box_sensitivity"]
        for width, diff, clip in zip(box["half_widths"], box["max_relative_difference"], box["clipped_fraction"]):
            print(f"box {width:g} m: max |V* - V*_largest| / V* = {100 * diff:.4f} %, clipped {100 * clip:.3f} %")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0
