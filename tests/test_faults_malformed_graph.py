"""Fault injection, long part: malformed messages into a running graph (faults_long).

The whole graph runs recorded (tau_max policy, MATI bound) while an injector node publishes, one
message every 10 ms wall in a fixed cycle, every defect of tests/faultutil.py on every topic some node subscribes to. Then:
- every injected message is rejected by every node subscribed to its topic, counted under its
  reason on /diagnostics (exactly: injected == rejected per node, topic and reason);
- the rejects are logged, throttled (at most one line per topic and reason per 5 s);
- no node crashes (all exit 0, no traceback) and the run ends;
- the run's cost, computed from the bag without the injected messages, is finite and the
  tracking error stays as small as in a clean run.
Figure benchmarks/faults/malformed.png, numbers results.json["malformed"].
"""

from __future__ import annotations

import math
import re
import time

import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402

import faultutil  # noqa: E402
from rosutil import executable, private_context, wait_for  # noqa: E402
from selftrig_ros.launcher import GRAPH_NODES, Graph  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, contract_class, stamp_ns, topic_qos  # noqa: E402
from selftrig_ros.nodes.readiness import Readiness  # noqa: E402

pytestmark = [pytest.mark.faults_long, pytest.mark.graph]

DOMAIN_ID = 81
DURATION = 60.0
INJECT_UNTIL_S = 22.0
INJECT_PERIOD_S = 0.01  # wall seconds between two injected messages
#: node -> topics it subscribes to (with the defects that apply there).
SUBSCRIPTIONS = {
    "plant_sim": {"cmd_vel": {}, "reference/pose": {}, "reference/twist": {},
                  "selftrig/next_transmission": {"frame_checked": False, "future_checked": False}},
    "particle_filter": {"selftrig/measurement": {}, "selftrig/reference_measurement": {},
                        "selftrig/transmission_lost": {}, "cmd_vel": {}},
    "trigger_controller": {"selftrig/estimate": {}, "selftrig/reference_measurement": {},
                           "selftrig/transmission_lost": {}},
}
#: An out-of-order stamp this far behind the clock is earlier than the last accepted message on
#: every topic with traffic (transmissions come at least every tau_max < 1 s). No traffic, no
#: "last": selftrig/transmission_lost carries none in a loss-free run, so it gets no out_of_order.
OUT_OF_ORDER_BEHIND_S = 3.0


def _kinds(topic: str) -> list[str]:
    options = [o for subs in SUBSCRIPTIONS.values() for t, o in subs.items() if t == topic][0]
    kinds = faultutil.kinds_for(topic, **options)
    return [k for k in kinds if not (k == "out_of_order" and topic == "selftrig/transmission_lost")]


INJECTOR_NAME = "fault_injector"


class Injector(Node):
    def __init__(self, ctx) -> None:
        super().__init__(INJECTOR_NAME, context=ctx)
        topics = sorted({t for subs in SUBSCRIPTIONS.values() for t in subs})
        # Depth 100 also for the latched schedule: a depth-1 history would replace one injected
        # sample by the next before delivery.
        self.pubs = {t: self.create_publisher(contract_class(t), t, self._qos(t)) for t in topics}
        self.queue = [(t, k) for k in faultutil.KINDS for t in topics if k in _kinds(t)]
        self.clock_ns = 0
        self.injected: dict[tuple[str, str], int] = {}
        self.keys: set = set()
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.create_subscription(ClockMsg, "/clock", lambda m: setattr(self, "clock_ns", stamp_ns(m.clock)), 10)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, 50)
        # Last: the graph starts only when every injector writer has matched its readers.
        self.readiness = Readiness(self)

    @staticmethod
    def _qos(topic: str):
        qos = topic_qos(topic)
        qos.depth = 100
        return qos

    def on_diagnostics(self, array) -> None:
        for status in array.status:
            self.diagnostics[status.name.lstrip("/")] = {kv.key: kv.value for kv in status.values}

    def inject_next(self) -> None:
        """Publish the next (topic, defect) of the cycle: one message per step, so that no
        subscriber's keep-last queue overflows with injected bursts (that would test the queue)."""
        topic, kind = self.queue[sum(self.injected.values()) % len(self.queue)]
        now = self.clock_ns
        last = now - round((OUT_OF_ORDER_BEHIND_S - faultutil.BACKWARDS_S) * NS_PER_S)
        msg = faultutil.malformed_message(topic, kind, now, last)
        self.pubs[topic].publish(msg)
        self.keys.add(faultutil.message_key(topic, msg))
        self.injected[(topic, kind)] = self.injected.get((topic, kind), 0) + 1


def test_malformed_messages_into_a_running_graph(tmp_path):
    for name in GRAPH_NODES + ("recorder",):
        executable(name)
    bag = tmp_path / "bag"
    overrides = {"plant_sim": {"duration": DURATION, "real_time_factor": 5.0},
                 "trigger_controller": dict(faultutil.CONTROLLER), "recorder": {"bag_path": str(bag), "use_sim_time": True}}
    with private_context(DOMAIN_ID) as ctx:
        injector = Injector(ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(injector)
        spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
        graph = Graph(domain_id=DOMAIN_ID, log_dir=tmp_path / "logs", overrides=overrides,
                      nodes=("recorder",) + GRAPH_NODES, observers=(INJECTOR_NAME,))
        try:
            graph.start()
            # Stale stamps lie STALE_S before the clock: start once they are >= 0.
            wait_for(lambda: injector.clock_ns > (faultutil.STALE_S + 1.0) * NS_PER_S, 120.0, step=spin,
                     what="sim time to pass STALE_S")
            started = time.monotonic()
            next_round = started
            while injector.clock_ns < INJECT_UNTIL_S * NS_PER_S and graph.processes["plant_sim"].process.poll() is None:
                if time.monotonic() >= next_round:
                    injector.inject_next()
                    next_round += INJECT_PERIOD_S
                spin()
            injection_wall = time.monotonic() - started

            def counted(node: str, topic: str, reason: str) -> int:
                return int(injector.diagnostics.get(node, {}).get(f"rejected/{topic}/{reason}", 0))

            def expected(node: str, topic: str, reason: str) -> int:
                return sum(n for (t, kind), n in injector.injected.items()
                           if t == topic and faultutil.KINDS[kind] == reason)

            pairs = [(node, topic, faultutil.KINDS[kind]) for node, subs in SUBSCRIPTIONS.items() for topic in subs
                     for kind in _kinds(topic)]
            # The nodes publish /diagnostics at 1 Hz: wait for the counts of the last round.
            try:
                wait_for(lambda: all(counted(*p) >= expected(*p) for p in set(pairs)), 20.0, step=spin,
                         what="/diagnostics to count every injected message")
            except AssertionError as exc:
                short = {p: (counted(*p), expected(*p)) for p in set(pairs) if counted(*p) < expected(*p)}
                rejected = {n: {k: v for k, v in d.items() if k.startswith("rejected/")}
                            for n, d in injector.diagnostics.items()}
                raise AssertionError(f"{exc}; (node, topic, reason): (counted, injected) {short}; "
                                     f"all rejects: {rejected}") from None
            counts = {p: counted(*p) for p in set(pairs)}
            fallbacks = int(injector.diagnostics["plant_sim"].get("fallback_transmissions", 0))
            plant = graph.processes["plant_sim"].process
            wait_for(lambda: plant.poll() is not None, 180.0, step=spin, what="the end of the run")
            result = graph.wait(timeout=10.0)
        finally:
            graph.stop()
            executor.shutdown()
            injector.destroy_node()
    logs = {name: p.log_path.read_text(errors="replace") for name, p in graph.processes.items()}
    crashes = {name: int(code != 0 or "Traceback" in logs[name]) for name, code in result.returncodes.items()}
    clean = faultutil.filtered_bag(bag, tmp_path / "bag_without_injected", injector.keys)
    metrics = faultutil.bag_metrics(clean)
    rows = []
    for node, subs in SUBSCRIPTIONS.items():
        for topic in subs:
            for reason in sorted({faultutil.KINDS[k] for k in _kinds(topic)}):
                pattern = re.compile(rf"rejected {re.escape(topic)} \({reason}\)")
                rows.append({"node": node, "topic": topic, "reason": reason,
                             "injected": expected(node, topic, reason), "rejected": counts[(node, topic, reason)],
                             "log_lines": len(pattern.findall(logs[node])), "crashes": crashes[node]})
    faultutil.malformed_figure(faultutil.CAMPAIGN_DIR / "malformed.png", rows,
                               f"malformed messages into a running graph ({sum(r['injected'] for r in rows)} "
                               f"deliveries, {len(injector.keys)} messages)")
    faultutil.write_results(faultutil.CAMPAIGN_DIR, "malformed", {
        "rows": rows, "messages_injected": len(injector.keys), "injection_wall_s": injection_wall,
        "crashes": crashes, "run_ok": result.ok, "plant_fallback_transmissions": fallbacks, "run_metrics_without_injected": metrics})
    assert result.ok, f"{result.problems} {result.returncodes}"
    assert sum(crashes.values()) == 0
    assert fallbacks == 0, "an injected message displaced a schedule of the controller"
    for row in rows:
        assert row["injected"] > 0 and row["rejected"] == row["injected"], row
        # Logged, but throttled: one line per topic and reason per 5 s of wall time at most.
        assert 1 <= row["log_lines"] <= math.ceil(result.wall_seconds / 5.0) + 1, row
    assert metrics["finite"] and metrics["max_error_m"] < 0.75 and metrics["late_max_error_m"] < 0.25, metrics
