"""``selftrig graph``: the node graph as processes (the pip-only stand-in for ``ros2 launch``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selftrig_ros.cli.options import (DOMAIN_ID, POSITIVE_SECONDS, REAL_TIME_FACTOR, SECONDS, Bounded,
                                      add_problem_arguments, problem_overrides)
from selftrig_ros.launcher import MAX_ROBOTS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("graph", help="run the node graph (plant, reference, filter, controller)")
    parser.add_argument("--duration", type=SECONDS, default=12.0, metavar="S", help="sim seconds to run (default 12)")
    parser.add_argument("--rate", type=REAL_TIME_FACTOR, default=None, metavar="R",
                        help="real-time factor: sim seconds per wall second (default: the parameter file's)")
    parser.add_argument("--robots", type=Bounded(int, low=1, high=MAX_ROBOTS), default=1, metavar="N",
                        help="fleet size: one plant_sim simulating robot1 ... robotN on one /clock, and a reference "
                             "generator, filter and controller per robot in /robotk (default 1: one robot, "
                             "no namespace)")
    parser.add_argument("--executor", default=None, choices=("single", "events"),
                        help="executor of every graph node: single (SingleThreadedExecutor) or events "
                             "(rclpy's experimental EventsExecutor, less CPU) (default: the parameter file's)")
    parser.add_argument("--policy", default=None, choices=("adp", "tau_max", "periodic", "event"),
                        help="triggering policy (default: the parameter file's)")
    parser.add_argument("--fallback", default=None, choices=("none", "tau_max"),
                        help="what the controller runs when the adp model is unusable")
    parser.add_argument("--transmit-at-reference-changes", action="store_true",
                        help="the controller also transmits at each of its reference_changes (the parameter "
                             "file's: the case study's switches), as with a planner that announces them (not the "
                             "paper's scheme)")
    parser.add_argument("--record", type=Path, default=None, metavar="DIR",
                        help="also run the recorder node, writing a bag at DIR (must not exist)")
    parser.add_argument("--params", type=Path, default=None, metavar="FILE",
                        help="parameter YAML (default: the installed config/selftrig.yaml)")
    parser.add_argument("--domain-id", type=DOMAIN_ID, default=0, metavar="N", help="ROS_DOMAIN_ID (default 0)")
    parser.add_argument("--log-dir", type=Path, default=Path("build/graph"), metavar="DIR",
                        help="one <node>.log per process (default build/graph)")
    parser.add_argument("--realtime-priority", type=Bounded(int, low=0, high=99), default=0, metavar="N",
                        help="run particle_filter and trigger_controller under SCHED_FIFO priority N (1..99) "
                             "for the lowest measurement -> cmd_vel latency; needs CAP_SYS_NICE or ulimit -r "
                             "(default 0: normal scheduling)")
    parser.add_argument("--timeout", type=POSITIVE_SECONDS, default=None, metavar="S",
                        help="wall seconds before the run is aborted (default: 60 + 3 x duration / rate)")
    add_problem_arguments(parser, default=None)
    parser.set_defaults(func=run)


def problem_parameters(args: argparse.Namespace, log_dir: Path) -> dict[str, dict]:
    """Node overrides that hand the problem of --config/--set/--tau-max to the graph ({} when none is given).

    The resolved problem is written to LOG_DIR/problem.yaml and passed as the ``problem``
    parameter of particle_filter and trigger_controller (which refuse explicit parameters that
    disagree with it); plant_sim, which has no ``problem`` parameter, gets the measurement noise
    box ``nu_half_width`` of the problem.
    """
    from selftrig_ros.core.problem import DEFAULT_PROBLEM, dump_problem, load_problem

    overrides = problem_overrides(args)
    if args.config is None and not overrides:
        return {}
    problem = load_problem(args.config or DEFAULT_PROBLEM, overrides)
    log_dir.mkdir(parents=True, exist_ok=True)
    path = (log_dir / "problem.yaml").resolve()
    path.write_text(f"# selftrig graph: --config {args.config or DEFAULT_PROBLEM} "
                    f"{' '.join('--set ' + o for o in overrides)}\n{dump_problem(problem)}")
    return {"plant_sim": {"nu_half_width": list(problem.noise.nu_half_width)},
            "particle_filter": {"problem": str(path)}, "trigger_controller": {"problem": str(path)}}


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.launcher import GRAPH_NODES, run_graph, run_overrides

    if args.record is not None and args.record.exists():
        raise ValueError(f"--record {args.record} already exists")
    overrides = run_overrides(duration=args.duration, real_time_factor=args.rate, policy=args.policy,
                              fallback=args.fallback, record=None if args.record is None else args.record.resolve(),
                              executor=args.executor,
                              transmit_at_reference_changes=args.transmit_at_reference_changes or None)
    for node, values in problem_parameters(args, args.log_dir).items():
        overrides.setdefault(node, {}).update(values)
    nodes = GRAPH_NODES if args.record is None else ("recorder",) + GRAPH_NODES
    timeout = args.timeout if args.timeout is not None else 60.0 + 3.0 * args.duration / (args.rate or 1.0)
    result = run_graph(domain_id=args.domain_id, log_dir=args.log_dir, timeout=timeout, params_file=args.params,
                       overrides=overrides, nodes=nodes, robots=args.robots, realtime_priority=args.realtime_priority)
    for name, code in result.returncodes.items():
        print(f"{name}: exit {code}")
    for problem in result.problems:
        print(f"problem: {problem}", file=sys.stderr)
    print(f"{'ok' if result.ok else 'FAILED'} in {result.wall_seconds:.1f} s wall; logs in {result.log_dir}")
    return 0 if result.ok else 1
