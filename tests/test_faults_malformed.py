"""Fault injection, fast part: malformed messages on every subscribed topic of every node.

Each node runs in-process in its own private context; an injector node publishes, on each topic
the node subscribes to, one valid message and then one message per defect (NaN, Inf, a huge
value, a wrong frame_id, a stamp from the future, a stale stamp, a stamp earlier than the last
accepted one). Every defect must be rejected with its reason in the node's counters (what
/diagnostics carries), no callback may raise, and the node must still do its job afterwards.
A genuine sim reset (the clock itself jumping back) must reset the node instead.
The reduced figure goes to build/faults/malformed_fast.png (the graph-wide campaign in
test_faults_long.py writes benchmarks/faults/malformed.png).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

import faultutil  # noqa: E402
from rosutil import private_context, wait_for  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, contract_class, stamp_ns, to_stamp, topic_qos  # noqa: E402
from selftrig_ros.nodes.runtime import RunComplete, make_executor, spin_once  # noqa: E402
from selftrig_ros.nodes.readiness import Readiness  # noqa: E402

DOMAIN_FILTER, DOMAIN_CONTROLLER, DOMAIN_PLANT = 70, 71, 72
T_NS = 20 * NS_PER_S  # node clock during the injections (sim-time nodes)
ROWS: list[dict] = []


@pytest.fixture(scope="module", autouse=True)
def _figure():
    yield
    if ROWS:
        faultutil.malformed_figure(faultutil.FAST_DIR / "malformed_fast.png", ROWS,
                                   "malformed messages, one node at a time (fast test)")
        faultutil.write_results(faultutil.FAST_DIR, "malformed_fast", {"rows": ROWS})


class Injector(Node):
    def __init__(self, ctx, topics: list[str]) -> None:
        super().__init__("fault_injector", context=ctx)
        self.pubs = {t: self.create_publisher(contract_class(t), t, topic_qos(t)) for t in topics}
        self.clock = self.create_publisher(ClockMsg, "/clock", 10)
        self.received: dict[str, list] = {}

    def listen(self, topic: str) -> None:
        self.create_subscription(contract_class(topic), topic,
                                 lambda m: self.received.setdefault(topic, []).append(m), topic_qos(topic))

    def join(self, on_go) -> None:
        """Take part in the readiness handshake (after the last listen): the plant starts on it."""
        self.readiness = Readiness(self, on_go=on_go)


def _inject_all(node, injector: Injector, executor, topics: dict[str, dict], now_ns) -> list[dict]:
    """Valid message then each defect on each topic; one row per (topic, defect).

    Each message is stamped against the node's clock when it is sent, not when the list was
    made: the plant's clock runs at 10x, and a defect stamped seconds before it arrives would be
    judged as another defect (a late out_of_order one as stale_stamp). For the same reason a
    fresh valid message goes right before the out_of_order one, which is 0.5 s earlier than it.
    """
    counters = node.diagnostics.counters
    rows = []
    for topic, options in topics.items():
        wait_for(lambda: injector.pubs[topic].get_subscription_count() > 0, 10.0,
                 step=lambda: spin_once(executor, 0.01), what=f"{topic} discovery")
        crashes = 0

        def step():
            nonlocal crashes
            try:
                spin_once(executor, 0.01)
            except Exception:  # a callback raised: exactly what must never happen
                crashes += 1

        def send(msg, kind) -> None:
            nonlocal crashes
            crashes = 0
            before = dict(counters)
            received = f"received/{topic}"
            injector.pubs[topic].publish(msg)
            wait_for(lambda: counters.get(received, 0) > before.get(received, 0), 10.0, step=step,
                     what=f"{node.get_name()} to receive {topic} ({kind or 'valid'})")
            if kind is None:
                return
            reason = faultutil.KINDS[kind]
            key = f"rejected/{topic}/{reason}"
            rows.append({"node": node.get_name(), "topic": topic, "kind": kind, "reason": reason, "injected": 1,
                         "rejected": int(counters.get(key, 0) - before.get(key, 0) == 1
                                         and faultutil.rejected_total(counters, topic)
                                         - faultutil.rejected_total(before, topic) == 1),
                         "crashes": crashes})

        def send_valid() -> int:
            msg = faultutil.valid_message(topic, now_ns())
            send(msg, None)
            return stamp_ns(msg.stamp if isinstance(msg, Header) else msg.header.stamp)

        last_ns = send_valid()
        for kind in faultutil.kinds_for(topic, **options):
            if kind == "out_of_order":
                last_ns = send_valid()
            send(faultutil.malformed_message(topic, kind, now_ns(), last_ns), kind)
    ROWS.extend(rows)
    return rows


def _assert_all_rejected(rows: list[dict]) -> None:
    missed = [(r["topic"], r["kind"]) for r in rows if not r["rejected"]]
    assert not missed, f"defects accepted (or counted under another reason): {missed}"
    assert sum(r["crashes"] for r in rows) == 0


def _set_clock(injector, node, executor, t_ns: int) -> None:
    def step():
        injector.clock.publish(ClockMsg(clock=to_stamp(t_ns)))
        spin_once(executor, 0.02)
    wait_for(lambda: node.get_clock().now().nanoseconds == t_ns, 10.0, step=step, what="the node clock")


def _pair(injector, stamp: int, x: float = 0.1) -> None:
    measurement = faultutil.valid_message("selftrig/measurement", stamp)
    measurement.vector.x = x
    injector.pubs["selftrig/measurement"].publish(measurement)
    injector.pubs["selftrig/reference_measurement"].publish(faultutil.valid_message("selftrig/reference_measurement", stamp))


def test_particle_filter_rejects_every_defect_and_keeps_filtering():
    from selftrig_ros.nodes.particle_filter import ParticleFilterNode

    topics = ["selftrig/measurement", "selftrig/reference_measurement", "selftrig/transmission_lost", "cmd_vel"]
    with private_context(DOMAIN_FILTER) as ctx:
        pf = ParticleFilterNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                                  Parameter("n_particles", value=200),
                                                                  Parameter("command_wait", value=0.0)])
        injector = Injector(ctx, topics)
        injector.listen("selftrig/estimate")
        executor = make_executor(context=ctx)
        for n in (pf, injector):
            executor.add_node(n)
        try:
            _set_clock(injector, pf, executor, T_NS)
            rows = _inject_all(pf, injector, executor, {t: {} for t in topics}, lambda: T_NS)
            _assert_all_rejected(rows)
            assert "time_resets" not in pf.diagnostics.counters, "an out-of-order message reset the filter"
            estimates = injector.received.setdefault("selftrig/estimate", [])
            # The valid pair at T initialised the filter; the next transmission is filtered.
            wait_for(lambda: len(estimates) == 1, 10.0, step=lambda: spin_once(executor, 0.01),
                     what="the estimate of the valid pair")
            _set_clock(injector, pf, executor, T_NS + NS_PER_S // 5)
            _pair(injector, T_NS + NS_PER_S // 5)
            wait_for(lambda: len(estimates) == 2, 10.0, step=lambda: spin_once(executor, 0.01),
                     what="the estimate after the injections")
            assert stamp_ns(estimates[1].header.stamp) == T_NS + NS_PER_S // 5
            assert np.isfinite(estimates[1].pose.covariance).all()
            # A genuine sim reset: the clock jumps back, then data follows it.
            _set_clock(injector, pf, executor, 2 * NS_PER_S)
            _pair(injector, 2 * NS_PER_S)
            wait_for(lambda: len(estimates) == 3, 10.0, step=lambda: spin_once(executor, 0.01),
                     what="the estimate after the sim reset")
            assert pf.diagnostics.counters["time_resets"] == 1
            assert stamp_ns(estimates[2].header.stamp) == 2 * NS_PER_S
        finally:
            executor.shutdown()
            pf.destroy_node()
            injector.destroy_node()


def test_trigger_controller_rejects_every_defect_and_keeps_deciding():
    from selftrig_ros.nodes.trigger_controller import TriggerController

    topics = ["selftrig/estimate", "selftrig/reference_measurement", "selftrig/transmission_lost"]
    with private_context(DOMAIN_CONTROLLER) as ctx:
        controller = TriggerController(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
            Parameter("policy", value="tau_max"), Parameter("problem_set", value="tau_max=constant:0.25")])
        injector = Injector(ctx, topics)
        injector.listen("cmd_vel")
        executor = make_executor(context=ctx)
        for n in (controller, injector):
            executor.add_node(n)
        try:
            _set_clock(injector, controller, executor, T_NS)
            # The reference first: the valid estimate at T is then decided at once.
            rows = _inject_all(controller, injector, executor,
                               {t: {} for t in ("selftrig/reference_measurement", "selftrig/estimate",
                                                "selftrig/transmission_lost")}, lambda: T_NS)
            _assert_all_rejected(rows)
            assert "time_resets" not in controller.diagnostics.counters
            commands = injector.received.setdefault("cmd_vel", [])
            for stamp in (T_NS + NS_PER_S // 4, 2 * NS_PER_S):  # after the injections; after a sim reset
                _set_clock(injector, controller, executor, stamp)
                injector.pubs["selftrig/reference_measurement"].publish(
                    faultutil.valid_message("selftrig/reference_measurement", stamp))
                injector.pubs["selftrig/estimate"].publish(faultutil.valid_message("selftrig/estimate", stamp))
                wait_for(lambda: commands and stamp_ns(commands[-1].header.stamp) == stamp, 10.0,
                         step=lambda: spin_once(executor, 0.01), what=f"the command for {stamp} ns")
                assert np.isfinite([commands[-1].twist.linear.x, commands[-1].twist.angular.z]).all()
            assert controller.diagnostics.counters["time_resets"] == 1
            assert [stamp_ns(c.header.stamp) for c in commands] == [T_NS, T_NS + NS_PER_S // 4, 2 * NS_PER_S]
        finally:
            executor.shutdown()
            controller.destroy_node()
            injector.destroy_node()


def _set_real_time_factor(plant, rate: float) -> None:
    result = plant.set_parameters([Parameter("real_time_factor", value=rate)])[0]
    assert result.successful, result.reason


def test_plant_rejects_every_defect_and_finishes_its_run():
    from selftrig_ros.nodes.plant_sim import PlantSim

    topics = ["cmd_vel", "selftrig/next_transmission", "reference/pose", "reference/twist"]
    with private_context(DOMAIN_PLANT) as ctx:
        plant = PlantSim(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in dict(
            duration=40.0, real_time_factor=10.0, lockstep=False, reference_max_age=0.0, startup_timeout=20.0,
            participants=["fault_injector"]).items()])
        injector = Injector(ctx, topics)
        for topic in ("selftrig/measurement", "selftrig/reference_measurement"):
            injector.listen(topic)

        def startup_samples():  # the injector stands in for the generator and the controller
            injector.pubs["reference/twist"].publish(faultutil.valid_message("reference/twist", 0))
            injector.pubs["reference/pose"].publish(faultutil.valid_message("reference/pose", 0))
            injector.pubs["selftrig/next_transmission"].publish(Header(stamp=to_stamp(0)))
        injector.join(startup_samples)
        executor = make_executor(context=ctx)
        for n in (plant, injector):
            executor.add_node(n)
        try:
            wait_for(lambda: plant.phase != "startup", 20.0, step=lambda: spin_once(executor, 0.02),
                     what="plant start-up")
            wait_for(lambda: plant.t_ns > 8 * NS_PER_S, 20.0, step=lambda: spin_once(executor, 0.01),
                     what="sim time to pass max_age")
            # At 10x a message's stamp ages 10 sim seconds per wall second: a round trip slowed to
            # 0.5 s by a loaded machine made a valid stamp stale (max_age 5 s) and an out_of_order
            # one count as stale_stamp (1 round in 50 beside a CPU hog). The injection runs at real
            # time, the rest of the run at 10x (real_time_factor is a runtime parameter).
            _set_real_time_factor(plant, 1.0)
            rows = _inject_all(plant, injector, executor,
                               {"cmd_vel": {}, "reference/pose": {}, "reference/twist": {},
                                "selftrig/next_transmission": {"frame_checked": False, "future_checked": False}},
                               lambda: plant.t_ns)
            _set_real_time_factor(plant, 10.0)
            _assert_all_rejected(rows)
            with pytest.raises(RunComplete):
                wait_for(lambda: False, 30.0, step=lambda: spin_once(executor, 0.01), what="end of run")
            assert plant.t_ns == 40 * NS_PER_S
            assert np.isfinite(plant.robots[0].pose).all() and np.isfinite(plant.robots[0].u).all()
            assert np.abs(plant.robots[0].u).max() < 10.0, "a malformed command reached the robot"
        finally:
            executor.shutdown()
            plant.destroy_node()
            injector.destroy_node()
