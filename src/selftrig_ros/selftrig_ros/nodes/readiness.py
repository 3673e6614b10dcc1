"""Start-up readiness handshake: sim time starts only when every endpoint of the run is matched.

Why
---
DDS matching is per pair of endpoints and each side matches on its own: a reader can have
matched a writer that has not matched it yet, and a volatile writer delivers only to the readers
*it* has matched. A node that starts sending when the graph shows its peer (or when its own
readers look matched) loses its first samples now and then; in CI, 1 run in about 15 lost the
filter's first estimate to the controller, so the first schedule was missed. Counting endpoints
in the graph cannot tell which side has matched; each node can only see its own side. So every
node reports its own side, and one node decides.

Protocol
--------
Every node of a run (the graph nodes, the recorder, any observer such as a test probe) owns one
:class:`Readiness`. It publishes one latched sample on ``/selftrig/readiness`` (global: one
handshake per run, for every robot of a fleet; diagnostic_msgs/DiagnosticStatus), again when
it changes, and every :data:`HEARTBEAT_PERIOD` until the run starts:

``name``
    the node's fully qualified name.
``values['publishes']``, ``values['subscribes']``
    the resolved topics the node writes and reads (its endpoints, except /rosout,
    /parameter_events, /diagnostics and the readiness topic itself), space separated.
``values['ready_for']``
    the nodes whose declarations it has accounted for.
``level``, ``message``
    OK when each of its writers has matched one reader per declared node that reads the topic
    (and at least as many as the graph shows), and each of its readers has matched one writer per
    declared node that writes the topic (and as many as the graph shows); WARN otherwise, with
    what is missing in ``message`` (``ros2 topic echo /selftrig/readiness`` shows who waits for what).
``values['state']``
    only the coordinator's: ``waiting``, ``go`` or ``running``.

The coordinator (plant_sim, the owner of sim time) expects a list of participants. It publishes
``go`` once every participant has declared, is OK and is ready for every participant and for the
coordinator, and it is OK itself. On ``go`` the nodes that send something before sim time starts
send it (the reference generator its t = 0 sample, the controller its initial schedule); each
such sample reaches every declared reader, because each writer has matched them all. The
coordinator starts sim time when it has those samples and publishes ``running``; the others then
stop evaluating (no start-up wake-ups during the run). A coordinator that starts again (a
restarted plant) publishes ``waiting`` and the handshake runs again. A node that joins a running
graph (a restarted filter) sees ``running`` first and sends no start-up samples.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from selftrig_ros.nodes.messages import topic_qos
from selftrig_ros.topics import DIAGNOSTICS, READINESS

#: Endpoints every rclpy node has, or that no run depends on.
_INFRASTRUCTURE = ("/rosout", "/parameter_events", DIAGNOSTICS)
#: Wall period of the start-up evaluation [s]: matching takes tens of milliseconds.
EVALUATION_PERIOD = 0.05
WAITING, GO, RUNNING = "waiting", "go", "running"
_STATES = (WAITING, GO, RUNNING)
#: A reader keeps this many samples: declarations of several nodes can arrive in one burst
#: (the topic has one instance, so an overflow drops the oldest samples of any node).
_READER_DEPTH = 1000
#: Until the run starts, a node republishes its declaration this often [s] even when it did not
#: change: a reader that lost a node's last sample (its queue overflowed while the node was busy
#: starting; a fleet of three robots has eleven nodes declaring at once) gets it again, instead of
#: waiting for it until the start-up timeout.
HEARTBEAT_PERIOD = 1.0


@dataclass(frozen=True)
class Declaration:
    """One node's readiness sample (see the module docstring for the fields)."""

    name: str
    publishes: frozenset[str]
    subscribes: frozenset[str]
    ready: bool
    ready_for: frozenset[str]
    message: str = ""
    state: str = ""

    def to_message(self) -> DiagnosticStatus:
        values = [KeyValue(key="publishes", value=" ".join(sorted(self.publishes))),
                  KeyValue(key="subscribes", value=" ".join(sorted(self.subscribes))),
                  KeyValue(key="ready_for", value=" ".join(sorted(self.ready_for)))]
        if self.state:
            values.append(KeyValue(key="state", value=self.state))
        return DiagnosticStatus(level=DiagnosticStatus.OK if self.ready else DiagnosticStatus.WARN,
                                name=self.name, hardware_id="selftrig_ros", message=self.message, values=values)

    @classmethod
    def from_message(cls, msg: DiagnosticStatus) -> "Declaration":
        """Parse a readiness sample.

        Raises
        ------
        ValueError
            When the name is not a fully qualified node name, a key is missing or the state is
            unknown (the message names the value).
        """
        if not msg.name.startswith("/"):
            raise ValueError(f"readiness name {msg.name!r} is not a fully qualified node name")
        values = {kv.key: kv.value for kv in msg.values}
        missing = [key for key in ("publishes", "subscribes", "ready_for") if key not in values]
        if missing:
            raise ValueError(f"readiness of {msg.name!r} lacks {', '.join(missing)}")
        state = values.get("state", "")
        if state and state not in _STATES:
            raise ValueError(f"readiness of {msg.name!r}: state {state!r} is not one of {', '.join(_STATES)}")
        return cls(name=msg.name, publishes=frozenset(values["publishes"].split()),
                   subscribes=frozenset(values["subscribes"].split()), ready=msg.level == DiagnosticStatus.OK,
                   ready_for=frozenset(values["ready_for"].split()), message=msg.message, state=state)


def missing_matches(declarations: Iterable[Declaration], writers: Iterable[tuple[str, int, int]],
                    readers: Iterable[tuple[str, int, int]]) -> list[str]:
    """What one node still waits for, from its own matched counts and the declarations it knows.

    Parameters
    ----------
    declarations : every known declaration, the node's own included.
    writers : ``(topic, matched readers, readers the graph shows)`` for each of the node's writers.
    readers : ``(topic, matched writers, writers the graph shows)`` for each of its readers.

    Returns
    -------
    One entry per endpoint that has matched fewer peers than the declarations (or the graph) say;
    empty when the node is ready.
    """
    declarations = list(declarations)
    missing = []
    for topic, matched, in_graph in writers:
        needed = max(sum(topic in d.subscribes for d in declarations), in_graph)
        if matched < needed:
            missing.append(f"{topic}: {matched} of {needed} readers matched")
    for topic, matched, in_graph in readers:
        needed = max(sum(topic in d.publishes for d in declarations), in_graph)
        if matched < needed:
            missing.append(f"{topic}: {matched} of {needed} writers matched")
    return missing


def missing_participants(declarations: dict[str, Declaration], coordinator: str,
                         participants: Iterable[str]) -> list[str]:
    """Why the coordinator cannot say ``go`` yet; empty when it can.

    Every participant and the coordinator itself must have declared, be ready, and be ready for
    every participant and for the coordinator.
    """
    expected = frozenset(participants) | {coordinator}
    missing = []
    for name in sorted(expected):
        declaration = declarations.get(name)
        if declaration is None:
            missing.append(f"{name}: not declared")
        elif not declaration.ready:
            missing.append(f"{name}: {declaration.message}")
        elif not expected <= declaration.ready_for:
            missing.append(f"{name}: not yet ready for {', '.join(sorted(expected - declaration.ready_for))}")
    return missing


class Readiness:
    """The handshake endpoint of one node (create it after the node's publishers and subscriptions).

    Parameters
    ----------
    node : the owning node.
    on_go : called once per start-up when the coordinator says ``go`` (not when this node joins
        a graph that is running already).
    diagnostics : the node's nodes.diagnostics.Diagnostics, which counts malformed readiness samples
        (``rejected/selftrig/readiness/malformed``); None for nodes without one (test probes).
    coordinator : True for the owner of sim time, which decides the start with :meth:`missing`
        and :meth:`set_state`.
    """

    def __init__(self, node: Node, *, on_go: Callable[[], None] | None = None,
                 diagnostics=None, coordinator: bool = False) -> None:
        self._node = node
        self._on_go = on_go
        self._diagnostics = diagnostics
        self.name = node.get_fully_qualified_name()
        self._coordinator = coordinator
        self.state = WAITING if coordinator else ""
        self.coordinator_state = ""  # the last state seen from a coordinator ("" before any)
        self.declarations: dict[str, Declaration] = {}
        self._published: Declaration | None = None
        self._published_at = 0.0
        # Latched (topics.LATCHED_TOPICS): a node that joins late receives every node's last sample.
        self._publisher = node.create_publisher(DiagnosticStatus, READINESS, topic_qos(READINESS))
        self._subscription = node.create_subscription(DiagnosticStatus, READINESS, self._on_declaration,
                                                      topic_qos(READINESS, latched_depth=_READER_DEPTH))
        self._timer = node.create_timer(EVALUATION_PERIOD, self.evaluate, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.evaluate()

    @property
    def ready(self) -> bool:
        """This node's own side is matched (as of the last evaluation)."""
        return self._published is not None and self._published.ready

    def _endpoints(self, endpoints) -> list:
        own = (self._publisher, self._subscription)
        return [e for e in endpoints if e not in own and e.topic_name not in _INFRASTRUCTURE
                and e.topic_name != READINESS]

    def evaluate(self) -> None:
        """Recount this node's matches against the declarations and publish its sample if it changed."""
        node = self._node
        writers = self._endpoints(node.publishers)
        readers = self._endpoints(node.subscriptions)
        own = Declaration(name=self.name, publishes=frozenset(w.topic_name for w in writers),
                          subscribes=frozenset(r.topic_name for r in readers), ready=False, ready_for=frozenset())
        known = {**self.declarations, self.name: own}
        missing = missing_matches(
            known.values(),
            [(w.topic_name, w.get_subscription_count(), node.count_subscribers(w.topic_name)) for w in writers],
            [(r.topic_name, r.get_publisher_count(), node.count_publishers(r.topic_name)) for r in readers])
        declaration = Declaration(name=self.name, publishes=own.publishes, subscribes=own.subscribes,
                                  ready=not missing, ready_for=frozenset(known),
                                  message="; ".join(missing) if missing else "ready", state=self.state)
        self.declarations[self.name] = declaration
        now = time.monotonic()
        if declaration != self._published or now - self._published_at > HEARTBEAT_PERIOD:
            self._published, self._published_at = declaration, now
            self._publisher.publish(declaration.to_message())

    def announce(self) -> None:
        """Publish this node's last declaration again. At shutdown its acknowledgement shows
        that every participant of the run still reads (each one reads this topic), which
        nodes.runtime.shutdown waits for before it tears DDS down."""
        if self._published is not None:
            self._publisher.publish(self._published.to_message())

    def missing(self, participants: Iterable[str]) -> list[str]:
        """Coordinator: what keeps it from ``go`` (participants resolved in this node's namespace)."""
        namespace = self._node.get_namespace().rstrip("/")
        return missing_participants(self.declarations, self.name,
                                    (p if p.startswith("/") else f"{namespace}/{p}" for p in participants))

    def go_when_matched(self, participants: Sequence[str]) -> list[str]:
        """Coordinator, while ``waiting``: say ``go`` as soon as every participant is matched;
        returns what is still missing (empty once ``go`` was said, or in any later state)."""
        if self.state != WAITING:
            return []
        missing = self.missing(participants)
        if not missing:
            self._node.get_logger().info(f"every participant matched ({', '.join(participants)}): go")
            self.set_state(GO)
        return missing

    def set_state(self, state: str) -> None:
        """Coordinator: announce ``go`` or ``running``; stops the evaluation timer once running."""
        if state not in _STATES:
            raise ValueError(f"state {state!r} is not one of {', '.join(_STATES)}")
        self.state = state
        self.evaluate()
        if state == RUNNING:
            self._timer.cancel()

    def _on_declaration(self, msg: DiagnosticStatus) -> None:
        try:
            declaration = Declaration.from_message(msg)
        except ValueError as exc:
            if self._diagnostics is not None:
                self._diagnostics.rejected(READINESS, "malformed", str(exc))
            return
        if declaration.name == self.name:
            return
        self.declarations[declaration.name] = declaration
        if declaration.state and not self._coordinator:
            self._follow(declaration.state)
        if not self._timer.is_canceled():
            self.evaluate()

    def _follow(self, state: str) -> None:
        """Track the coordinator: start-up samples on ``go``; stop evaluating while it runs."""
        previous, self.coordinator_state = self.coordinator_state, state
        if state == previous:
            return
        if state == WAITING:
            self._timer.reset()  # a new start-up (a restarted coordinator)
        elif state == GO and previous != RUNNING:
            self._timer.cancel()
            if self._on_go is not None:
                self._on_go()
        elif state == RUNNING:
            self._timer.cancel()
