"""``selftrig echo TOPIC``: print messages as YAML, like ``ros2 topic echo``."""

from __future__ import annotations

import argparse
import sys
import time

from selftrig_ros.cli.options import POSITIVE_SECONDS
from selftrig_ros.core.errors import SelftrigError

DISCOVERY_TIMEOUT_S = 5.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("echo", help="print the messages of a topic as YAML")
    parser.add_argument("topic", help="topic name (contract topics need no publisher to resolve the type)")
    parser.add_argument("--once", action="store_true", help="print one message and exit")
    parser.add_argument("--timeout", type=POSITIVE_SECONDS, default=None, metavar="S",
                        help="stop after S seconds; error if no message arrived by then")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from selftrig_ros.graph import topic_type_name
    from selftrig_ros.nodes.messages import topic_qos
    from selftrig_ros.msgconv import message_to_yaml
    from selftrig_ros.topics import message_class, type_name_to_class_path

    deadline = float("inf") if args.timeout is None else time.monotonic() + args.timeout
    received = 0

    def on_message(message) -> None:
        nonlocal received
        received += 1
        sys.stdout.write(message_to_yaml(message) + "---\n")
        sys.stdout.flush()

    rclpy.init()
    node = None
    try:
        node = rclpy.create_node("selftrig_echo")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        discovery = DISCOVERY_TIMEOUT_S if args.timeout is None else args.timeout
        type_name = topic_type_name(node, args.topic, discovery, lambda: executor.spin_once(timeout_sec=0.05))
        node.create_subscription(message_class(type_name_to_class_path(type_name)), args.topic, on_message,
                                 topic_qos(args.topic, 100, latched_depth=100))
        while rclpy.ok() and time.monotonic() < deadline and not (args.once and received):
            executor.spin_once(timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))
    except LookupError as exc:
        raise SelftrigError(str(exc)) from None
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if args.timeout is not None and received == 0:
        raise SelftrigError(f"no message on {args.topic!r} within {args.timeout:g} s")
    return 0
