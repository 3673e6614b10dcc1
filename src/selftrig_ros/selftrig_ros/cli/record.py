"""``selftrig record DIR [TOPIC...]``: the recorder node, in-process, until a signal or --duration."""

from __future__ import annotations

import argparse

from selftrig_ros.cli.options import POSITIVE_SECONDS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("record", help="record topics into a new rosbag2 (MCAP) bag")
    parser.add_argument("bag", metavar="DIR", help="directory of the new bag (must not exist)")
    parser.add_argument("topics", nargs="*", metavar="TOPIC",
                        help="topics to record (default: every contract topic); "
                             "non-contract topics as name=package/msg/Type")
    parser.add_argument("--duration", type=POSITIVE_SECONDS, default=None, metavar="S",
                        help="stop after S wall-clock seconds (default: until SIGINT/SIGTERM)")
    parser.add_argument("--sim-time", action="store_true",
                        help="stamp log times with sim time from /clock (use_sim_time)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rclpy.parameter import Parameter

    from selftrig_ros.nodes.recorder import run as run_recorder

    overrides = [Parameter("bag_path", value=args.bag), Parameter("use_sim_time", value=args.sim_time)]
    if args.topics:
        overrides.append(Parameter("topics", value=list(args.topics)))
    return run_recorder([], parameter_overrides=overrides, duration_s=args.duration)
