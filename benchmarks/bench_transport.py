"""The platform's floor under the graph latency: one rclpy hop between two processes (not a pytest).

This process and an echo subprocess (this file with ``--echo``) each spin one node with rclpy's
SingleThreadedExecutor, as the selftrig nodes do; the echo node republishes every
Vector3Stamped it receives on ``selftrig/measurement`` to ``cmd_vel``-like ``bench/echo`` with
the graph's QoS (nodes.messages.topic_qos). Each round trip (publish -> echo callback -> publish
-> callback here) is timed with perf_counter, one message every 20 ms so that every one finds
both executors idle, as a transmission does. The graph's measurement -> cmd_vel path has two
such hops (plant -> filter -> controller) plus the filter update and the control law.

    .venv/bin/python benchmarks/bench_transport.py [--round-trips 500] [--domain-id 92] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from rosutil import private_context, ros_env, wait_for  # noqa: E402

DOMAIN_ID = 153  # apart from the test suite's domains (tests run beside benchmarks)
PING, ECHO = "selftrig/measurement", "bench/echo"
SPACING_S = 0.02


def echo(domain_id: int, seconds: float) -> None:
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.executors import SingleThreadedExecutor

    from selftrig_ros.nodes.messages import topic_qos

    with private_context(domain_id) as context:
        node = rclpy.create_node("bench_echo", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        publisher = node.create_publisher(Vector3Stamped, ECHO, topic_qos(PING))
        node.create_subscription(Vector3Stamped, PING, publisher.publish, topic_qos(PING))
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        node.destroy_node()


def measure(round_trips: int, domain_id: int) -> dict:
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.executors import SingleThreadedExecutor

    from selftrig_ros.nodes.messages import topic_qos

    budget = 60.0 + round_trips * SPACING_S * 2
    partner = subprocess.Popen([sys.executable, __file__, "--echo", "--domain-id", str(domain_id),
                                "--seconds", str(budget)], env=ros_env(domain_id))
    try:
        with private_context(domain_id) as context:
            node = rclpy.create_node("bench_ping", context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            sent: dict[int, float] = {}
            returned: dict[int, float] = {}
            node.create_subscription(Vector3Stamped, ECHO,
                                     lambda msg: returned.setdefault(int(msg.vector.x), time.perf_counter()),
                                     topic_qos(PING))
            publisher = node.create_publisher(Vector3Stamped, PING, topic_qos(PING))
            spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
            wait_for(lambda: publisher.get_subscription_count() > 0 and node.count_publishers(ECHO) > 0, 30,
                     step=spin, what="the echo node")
            for index in range(-20, round_trips):  # the first 20 warm the path up and are not counted
                message = Vector3Stamped()
                message.vector.x = float(index)
                sent[index] = time.perf_counter()
                publisher.publish(message)
                due = sent[index] + SPACING_S
                while time.perf_counter() < due:
                    spin()
            wait_for(lambda: len(returned) >= round_trips + 20, 10, step=spin, what="the last echoes")
            executor.shutdown()
            node.destroy_node()
    finally:
        partner.terminate()
        partner.wait(timeout=30)
    trips_ms = np.array([(returned[i] - sent[i]) * 1e3 for i in range(round_trips) if i in returned])
    return {"benchmark": "rclpy round trip between two processes (SingleThreadedExecutor, Vector3Stamped)",
            "round_trips": int(trips_ms.size), "spacing_s": SPACING_S,
            "round_trip_p50_ms": float(np.median(trips_ms)), "round_trip_p99_ms": float(np.percentile(trips_ms, 99)),
            "one_hop_p50_ms": float(np.median(trips_ms) / 2), "lost": round_trips - int(trips_ms.size)}


def main(argv: list[str] | None = None) -> dict | None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=500)
    parser.add_argument("--domain-id", type=int, default=DOMAIN_ID)
    parser.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        echo(args.domain_id, args.seconds)
        return None
    if args.round_trips < 1:
        parser.error(f"--round-trips must be >= 1, got {args.round_trips}")
    result = measure(args.round_trips, args.domain_id)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"transport: round trip p50 {result['round_trip_p50_ms']:.3f} ms, p99 {result['round_trip_p99_ms']:.3f} ms "
          f"({result['round_trips']} round trips)")
    return result


if __name__ == "__main__":
    main()
