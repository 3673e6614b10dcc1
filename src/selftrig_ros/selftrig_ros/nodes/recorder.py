"""``recorder`` node: write the contract topics into a rosbag2 bag (MCAP storage, version 9).

Raw CDR bytes from ``create_subscription(..., raw=True)`` go straight into
:class:`selftrig_ros.bagio.BagWriter`; nothing is deserialized. Log times are the node clock,
i.e. sim time under ``use_sim_time`` (0 until the first ``/clock`` arrives).

Parameters (read once at start-up, read-only)
---------------------------------------------
bag_path : string, required. Directory of the new bag; an existing path is refused.
topics : string array, default every topic of :data:`selftrig_ros.topics.TOPICS`. Contract topics
    by name (relative names resolve in the node's namespace); any other topic as
    ``name=package/msg/Type``.
executor : string, ``events`` (default) or ``single``, as every node's (nodes.parameters.ConfiguredNode).

A :class:`~selftrig_ros.nodes.parameters.ConfiguredNode` like the graph's nodes, run by the same
loop (nodes.runtime.run_node). Publishes ``/diagnostics`` at 1 Hz with the keys of every other
node (nodes.diagnostics): ``received/<topic>`` (messages written) and ``received_bytes/<topic>``
per topic (names as configured, without a leading slash), ``status/bag`` (the path).
Stops cleanly on SIGINT and SIGTERM (nodes.runtime.install_stop_signals), closing the bag in
``finally``; exit code 0 then, 1 for rejected parameters or an existing bag path.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from dataclasses import dataclass
from typing import Sequence

from rclpy.parameter import Parameter

from selftrig_ros.bagio import BagWriter, is_storable_type
from selftrig_ros.core.errors import ConfigError, SelftrigError
from selftrig_ros.nodes.messages import topic_qos
from selftrig_ros.nodes.parameters import ConfiguredNode, param
from selftrig_ros.nodes.readiness import Readiness
from selftrig_ros.nodes.runtime import run_node, spin_once
from selftrig_ros.topics import TOPICS, message_class, topic_spec, type_name_to_class_path

NODE_NAME = "recorder"
# A reliable keep-last reader drops its oldest unread sample when its queue is full, so the depth
# is the longest stall of the recorder (a busy machine, a slow disk) that loses nothing, per
# topic: 1000 held 1 s of /clock at 10x, and a one-hour run on a loaded machine lost /clock ticks
# while every slower stream was complete (benchmarks/bench_long_run.py); a 1.5 s SIGSTOP of the
# recorder reproduced it (675 of 6001 /clock lost). 20000 hold 2 s of /clock at 100x, 5 s at 40x.
QUEUE_DEPTH = 20000
#: On SIGINT/SIGTERM, take what is still queued (a recorder behind the graph) for at most this
#: long [s] before closing the bag: the node must still exit within 1 s of the signal.
DRAIN_LIMIT = 0.5


@dataclass(frozen=True)
class TopicSelection:
    """One topic to record: name as given, message type name and Python class path."""

    name: str
    type_name: str
    class_path: str


@dataclass(frozen=True)
class RecorderParams:
    """The recorder's parameters, read-only (a bag's path and topics are fixed when it is created).

    The node's ``executor`` parameter is the base's (nodes.parameters.ConfiguredNode), ``events``
    as for every node: beside a one-core CPU hog the stall test (tests/test_faults_recorder.py:
    the recorder frozen 1.5 s at 10x) lost the last 6 s of /clock with ``single`` (it could not
    work off its backlog before its drain limit) and passed 4 of 4 with ``events``.

    Raises
    ------
    ConfigError
        On an empty ``bag_path``, an empty or duplicated topic list, an unknown topic given
        without a type, or a malformed ``name=package/msg/Type`` entry (each names the value).
    """

    bag_path: str = param("", "directory of the new bag (MCAP storage); must not exist; required")
    topics: tuple[str, ...] = param(tuple(TOPICS), "topics to record: contract names (relative names resolve in "
                                    "the node's namespace), or 'name=package/msg/Type' for others")

    def __post_init__(self) -> None:
        if not self.bag_path.strip():
            raise ConfigError("parameter bag_path is required and must be a non-empty path, got ''")
        if not self.topics:
            raise ConfigError("parameter topics must name at least one topic, got []")
        names = [selection.name for selection in self.selections()]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise ConfigError(f"parameter topics names {duplicates} more than once")

    def selections(self) -> tuple[TopicSelection, ...]:
        return tuple(_parse_topic(entry) for entry in self.topics)


def _parse_topic(entry: str) -> TopicSelection:
    name, sep, type_name = entry.partition("=")
    name = name.strip()
    if not name:
        raise ConfigError(f"topics entry {entry!r} has an empty topic name")
    if sep:
        try:
            class_path = type_name_to_class_path(type_name.strip())
        except ValueError as exc:
            raise ConfigError(f"topics entry {entry!r}: {exc}") from None
        return TopicSelection(name, type_name.strip(), class_path)
    try:
        spec = topic_spec(name)
    except KeyError as exc:
        raise ConfigError(f"topics entry {entry!r}: {exc.args[0]}; give other topics as "
                          "'name=package/msg/Type'") from None
    return TopicSelection(name, spec.type_name, spec.class_path)


class RecorderNode(ConfiguredNode):
    """Subscribe raw to the configured topics and append every sample to one new bag.

    Raises
    ------
    ParameterError
        When the parameters are rejected.
    ConfigError
        When a topic's type is unknown to the Jazzy typestore (the node is destroyed before raising).
    BagFileError
        When ``bag_path`` exists already.
    """

    drains_after_stop = True  # after a stop it writes what is still queued (drain)

    def __init__(self, **node_kwargs) -> None:
        super().__init__(NODE_NAME, RecorderParams, **node_kwargs)
        self._writer: BagWriter | None = None
        try:
            self.topics = self.config.selections()
            unknown = [t.type_name for t in self.topics if not is_storable_type(t.type_name)]
            if unknown:
                raise ConfigError(f"parameter topics: message types {unknown} are unknown to the ROS 2 "
                                  "Jazzy typestore, so the bag could not describe them")
            self._writer = BagWriter(self.config.bag_path)
            self._subscribe_all()
        except (SelftrigError, ValueError):
            self.destroy_node()
            raise
        self.diagnostics.set_status("bag", self.config.bag_path)
        # Last: the declaration lists every subscription (nodes.readiness).
        self.readiness = Readiness(self, diagnostics=self.diagnostics)
        self.get_logger().info(f"recording {len(self.topics)} topics into {self.config.bag_path}")

    def _subscribe_all(self) -> None:
        assert self._writer is not None
        self.bag_topics: dict[str, str] = {}
        for selection in self.topics:
            bag_topic = self.resolve_topic_name(selection.name)
            self._writer.add_topic(bag_topic, selection.type_name)
            self.bag_topics[selection.name] = bag_topic
            key = selection.name.lstrip("/")
            # The base relays a callback's error: one writing the bag ends the recorder from its spin loop.
            self.create_subscription(
                message_class(selection.class_path), selection.name, functools.partial(self._on_message, bag_topic, key),
                topic_qos(selection.name, QUEUE_DEPTH, latched_depth=QUEUE_DEPTH), raw=True,
            )

    def _on_message(self, bag_topic: str, key: str, data: bytes) -> None:
        if self._writer is not None:
            self._writer.write(bag_topic, self.get_clock().now().nanoseconds, data)
            self.diagnostics.received(key)
            self.diagnostics.count(f"received_bytes/{key}", len(data))

    def drain(self, executor, limit: float) -> None:
        """Write what is still queued until a short spin brings nothing new or ``limit`` [s] passed."""
        deadline = time.monotonic() + limit
        while self._writer is not None and time.monotonic() < deadline:
            written = sum(stats.messages for stats in self._writer.stats.values())
            spin_once(executor, 0.01)
            if sum(stats.messages for stats in self._writer.stats.values()) == written:
                return

    def close_outputs(self) -> None:
        """Close the bag (footer + metadata.yaml); safe to call more than once (nodes.runtime.shutdown
        calls it before the DDS teardown, which it may leave out)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()

    def destroy_node(self) -> None:
        try:
            self.close_outputs()
        finally:
            super().destroy_node()


def run(args: list[str] | None = None, *, parameter_overrides: Sequence[Parameter] | None = None,
        duration_s: float | None = None) -> int:
    """Record until SIGINT, SIGTERM or ``duration_s`` wall seconds; return the exit code.

    Shared by the ``recorder`` executable and ``selftrig record``. A signal during start-up, where
    the bag is being created, only sets the stop flag; after the stop the recorder writes what is
    still queued (at most :data:`DRAIN_LIMIT`), and the bag is closed in ``finally``
    (nodes.runtime.run_node and nodes.runtime.shutdown).
    """
    deadline = math.inf if duration_s is None else time.monotonic() + duration_s
    return run_node(lambda: RecorderNode(parameter_overrides=list(parameter_overrides or [])), args,
                    deadline=deadline, interrupt_startup=False, recorder=True,
                    finish=lambda node, executor: node.drain(executor, DRAIN_LIMIT))


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == "__main__":
    main()
