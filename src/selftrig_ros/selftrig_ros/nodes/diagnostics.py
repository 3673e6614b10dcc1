"""Per-node counters, latencies and status on /diagnostics (one key scheme for every node)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from selftrig_ros.nodes.messages import topic_qos
from selftrig_ros.topics import DIAGNOSTICS


@dataclass
class _Latency:
    count: int = 0
    total: float = 0.0
    maximum: float = 0.0
    last: float = 0.0

    def add(self, seconds: float) -> None:
        self.count += 1
        self.total += seconds
        self.maximum = max(self.maximum, seconds)
        self.last = seconds


class Diagnostics:
    """Counters and latency statistics of one node, published on /diagnostics at 1 Hz (wall time).

    Keys in the DiagnosticStatus: ``received/<topic>``, ``rejected/<topic>/<reason>``,
    ``published/<topic>``, free counters, ``latency/<name>/{count,mean_s,max_s,last_s}`` and
    free-form ``status/<key>`` strings. The level is WARN while a warning is set (:meth:`warn`).
    """

    WARN_THROTTLE_S = 5.0

    def __init__(self, node: Node, period: float = 1.0) -> None:
        self._node = node
        self.counters: dict[str, int] = {}
        self.status: dict[str, str] = {}
        self._latency: dict[str, _Latency] = {}
        self._warning = ""
        self._last_warned: dict[str, float] = {}
        self._publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS, topic_qos(DIAGNOSTICS))
        self._timer = node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    # Topic keys without a leading slash (received/clock, not received//clock), as the recorder's.
    def received(self, topic: str) -> None:
        self.count(f"received/{topic.lstrip('/')}")

    def published(self, topic: str) -> None:
        self.count(f"published/{topic.lstrip('/')}")

    def rejected(self, topic: str, reason: str, detail: str) -> None:
        self.count(f"rejected/{topic.lstrip('/')}/{reason}")
        self.throttled_warning(f"{topic}/{reason}", f"rejected {topic} ({reason}): {detail}")

    def latency(self, name: str, seconds: float) -> None:
        self._latency.setdefault(name, _Latency()).add(seconds)

    def set_status(self, key: str, value: str) -> None:
        self.status[key] = value

    def warn(self, message: str) -> None:
        """Set the persistent warning shown with level WARN (e.g. running on a fallback policy)."""
        self._warning = message

    def throttled_warning(self, key: str, message: str) -> None:
        """Log ``message`` at most once per WARN_THROTTLE_S per ``key`` (wall time)."""
        now = time.monotonic()
        if now - self._last_warned.get(key, -math.inf) >= self.WARN_THROTTLE_S:
            self._last_warned[key] = now
            self._node.get_logger().warning(message)

    def snapshot(self) -> dict[str, str]:
        """All current values as strings (what the next /diagnostics message will carry)."""
        values = {key: str(value) for key, value in sorted(self.counters.items())}
        for name, stats in sorted(self._latency.items()):
            values[f"latency/{name}/count"] = str(stats.count)
            values[f"latency/{name}/mean_s"] = f"{stats.total / max(stats.count, 1):.6f}"
            values[f"latency/{name}/max_s"] = f"{stats.maximum:.6f}"
            values[f"latency/{name}/last_s"] = f"{stats.last:.6f}"
        values.update({f"status/{key}": value for key, value in sorted(self.status.items())})
        return values

    def publish(self) -> None:
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if self._warning else DiagnosticStatus.OK,
            name=self._node.get_fully_qualified_name(), hardware_id="selftrig_ros",
            message=self._warning or "ok",
            values=[KeyValue(key=k, value=v) for k, v in self.snapshot().items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)
