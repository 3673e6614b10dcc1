"""``selftrig topics``: list the graph's topics with types and measured rates."""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

from selftrig_ros.cli.options import POSITIVE_SECONDS

GRAPH_POLL_S = 0.2


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("topics", help="list topics with types and measured rates")
    parser.add_argument("--duration", type=POSITIVE_SECONDS, default=3.0, metavar="S",
                        help="measurement window in seconds (default 3)")
    parser.set_defaults(func=run)


@dataclass
class _Arrivals:
    """Arrival times [s, monotonic] of one topic's messages during the window."""

    type_name: str
    times: list[float] = field(default_factory=list)

    def record(self, _data) -> None:
        self.times.append(time.monotonic())

    def rate_hz(self) -> float | None:
        if len(self.times) < 2 or self.times[-1] <= self.times[0]:
            return None
        return (len(self.times) - 1) / (self.times[-1] - self.times[0])


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from selftrig_ros.nodes.messages import topic_qos
    from selftrig_ros.topics import message_class, type_name_to_class_path

    arrivals: dict[str, _Arrivals] = {}
    rclpy.init()
    node = None
    try:
        node = rclpy.create_node("selftrig_topics")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + args.duration
        next_poll = 0.0
        while rclpy.ok() and time.monotonic() < deadline:
            if time.monotonic() >= next_poll:
                next_poll = time.monotonic() + GRAPH_POLL_S
                # Subscribe to topics as they are discovered; raw: counting needs no decoding.
                for name, types in node.get_topic_names_and_types():
                    if name in arrivals or len(types) != 1:
                        continue
                    entry = arrivals[name] = _Arrivals(types[0])
                    try:
                        msg_type = message_class(type_name_to_class_path(types[0]))
                    except ValueError:
                        continue  # type not installed here: listed without a rate
                    node.create_subscription(msg_type, name, entry.record,
                                             topic_qos(name, 100, latched_depth=100), raw=True)
            executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    width = max((len(name) for name in arrivals), default=5)
    for name in sorted(arrivals):
        entry = arrivals[name]
        rate = entry.rate_hz()
        rate_text = "     - Hz" if rate is None else f"{rate:9.2f} Hz"
        print(f"{name:<{width}}  {rate_text}  {len(entry.times):6d} msgs  {entry.type_name}")
    return 0
