"""The whole node graph as processes (selftrig_ros.launcher), observed by an in-test probe node.

The probe takes part in the readiness handshake (nodes.readiness) as an observer: the plant
holds t = 0 until the probe's readers have matched every writer, so the probe sees every
transmission from the first one.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import TwistStamped, Vector3Stamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from rosutil import run_beside, executable, private_context, wait_for  # noqa: E402
from selftrig_ros.launcher import Graph  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, stamp_ns, topic_qos  # noqa: E402
from selftrig_ros.nodes.readiness import Readiness  # noqa: E402

pytestmark = pytest.mark.graph

DOMAIN_ID = 55
# A fresh domain per graph run: participants of the previous run linger in discovery for their
# lease (the graph would show their endpoints, which the new run would then wait for).
GRAPH_DOMAINS = itertools.count(57)
DURATION = 12.0
LATENESS_NS = 1_000_000  # 1 ms of sim time
PROBE_NAME = "graph_observer"


class Probe(Node):
    def __init__(self, ctx) -> None:
        super().__init__(PROBE_NAME, context=ctx)
        self.stamps: dict[str, list[int]] = {}
        self.true_errors: list[np.ndarray] = []
        for topic, cls in (("selftrig/measurement", Vector3Stamped), ("selftrig/transmission_lost", Header),
                           ("cmd_vel", TwistStamped), ("selftrig/next_transmission", Header),
                           ("selftrig/true_error", Vector3Stamped)):
            qos = topic_qos(topic, depth=1000)
            qos.depth = 1000  # also for the latched schedule: keep every sample, not only the last
            self.create_subscription(cls, topic, lambda msg, t=topic: self.on_message(t, msg), qos)
        self.readiness = Readiness(self)

    def on_message(self, topic: str, msg) -> None:
        header = msg if isinstance(msg, Header) else msg.header
        self.stamps.setdefault(topic, []).append(stamp_ns(header.stamp))
        if topic == "selftrig/true_error":
            self.true_errors.append(np.array([msg.vector.x, msg.vector.y, msg.vector.z]))


def _run_graph(tmp_path, controller: dict, plant: dict | None = None, realtime_priority: int = 0, during=None):
    """Run the graph to its end; ``during(probe)``, when given, is called after every spin of the
    observer (the run's sim time is the probe's latest measurement stamp)."""
    for name in ("plant_sim", "reference_generator", "particle_filter", "trigger_controller"):
        executable(name)
    overrides = {"plant_sim": {"duration": DURATION, "real_time_factor": 20.0, **(plant or {})},
                 "trigger_controller": controller}
    domain_id = next(GRAPH_DOMAINS)
    with private_context(domain_id) as ctx:
        probe = Probe(ctx)
        graph = Graph(domain_id=domain_id, log_dir=tmp_path / "logs", overrides=overrides,
                      observers=(PROBE_NAME,), realtime_priority=realtime_priority)
        result, logs = run_beside(graph, probe, timeout=90.0,
                                  during=None if during is None else lambda: during(probe))
    return result, probe, logs


def _check_run(result, probe, logs, *, settled_after: float = DURATION - 4.0, max_error: float = 0.75,
               late_error: float = 0.25) -> None:
    """Common checks; the error must stay below ``max_error`` [m] and be below 0.25 m from
    ``settled_after`` [sim s] on."""
    assert result.ok, f"{result.problems} {result.returncodes}\n" + "\n".join(f"--- {n}\n{t}" for n, t in logs.items())
    assert result.wall_seconds < 50.0
    delivered = probe.stamps.get("selftrig/measurement", [])
    lost = probe.stamps.get("selftrig/transmission_lost", [])
    transmissions = sorted(delivered + lost)
    assert transmissions[0] == 0
    assert len(transmissions) >= DURATION / 1.3  # every tau_max provider stays below 1.3 s
    # Every transmission after the first is at an instant the controller scheduled (<= 1 ms late).
    schedules = probe.stamps["selftrig/next_transmission"]
    assert schedules == sorted(set(schedules)), "schedules are strictly increasing"
    scheduled = [s for s in schedules if 0 < s <= DURATION * NS_PER_S]
    assert len(scheduled) == len(transmissions) - 1, "every scheduled instant before the end is a transmission"
    for k, (t, due) in enumerate(zip(transmissions[1:], scheduled)):
        assert abs(t - due) <= LATENESS_NS, f"transmission {k + 1} at {t} ns, scheduled {due} ns"
    assert probe.stamps["cmd_vel"] == transmissions, "one command per transmission, stamped with it"
    errors = np.asarray(probe.true_errors)
    assert len(errors) == len(transmissions)
    assert np.isfinite(errors).all()
    distance = np.hypot(errors[:, 0], errors[:, 1])
    last_seconds = np.asarray(transmissions) > settled_after * NS_PER_S
    # Starts 0.5 m off; the loop must keep the error small, also through the schedule switches.
    assert distance.max() < max_error, f"tracking error reached {distance.max():.3f} m"
    assert distance[last_seconds].max() < late_error, f"late tracking error {distance[last_seconds].max():.3f} m"


def test_graph_tau_max_policy(tmp_path):
    result, probe, logs = _run_graph(tmp_path, {"policy": "tau_max", "problem_set": "tau_max=mati"})
    _check_run(result, probe, logs)
    assert "selftrig/transmission_lost" not in probe.stamps


def test_graph_with_link_losses_predicts_and_still_follows_the_schedule(tmp_path):
    result, probe, logs = _run_graph(tmp_path, {"policy": "tau_max", "problem_set": "tau_max=mati"}, {"drop_probability": 0.3})
    # A loss near the switch to (2, 2) at 8.8 s leaves the controller on the old w_hat for one
    # more interval (0.57 m with this seed); the error must have settled 1.7 s after the switch.
    _check_run(result, probe, logs, settled_after=10.5)
    assert len(probe.stamps["selftrig/transmission_lost"]) >= 5


def test_graph_adp_policy(tmp_path):
    """The shipped value network (trained with the default lmi tau_max) drives the schedule."""
    result, probe, logs = _run_graph(tmp_path, {"policy": "adp", "problem_set": "tau_max=lmi"})
    # lmi allows intervals up to 1.28 s (mati: 0.5 s), so the error grows more between samples,
    # most at the switch to (2, 2) at 8.8 s, and settles later than with mati. Since the dual-cell
    # lookup (tau_max 0.834 s instead of 0.669 s at (1, 1)) the simulator's max ||x|| (x3 counted
    # like metres) over 200 runs has median 2.04, p90 2.88 (docs/results/evaluate.json; it was
    # 1.60 +- 0.08 on average with the old bound); one graph run reached 1.97 m in position.
    # With S = 15 the optimum samples as rarely as allowed, so the (2, 2) segment has not settled
    # to 0.25 m 1.7 s after its switch any more: one run had 0.91, 0.29, 0.33, 0.66, 0.40 m at
    # the transmissions after 10.5 s (tracking cost 3.53 against 3.24 with the old bound, J 187.5
    # against 197.5 in evaluate.json). These bounds check that the loop stays stable and bounded.
    _check_run(result, probe, logs, max_error=3.0, settled_after=10.5, late_error=1.5)


def test_a_runtime_policy_change_changes_the_schedule_from_the_next_transmission(tmp_path):
    """`ros2 param set /trigger_controller policy periodic` mid-run, as a parameter client."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    switch_at = 4 * NS_PER_S
    request: dict = {}

    def switch(probe: Probe) -> None:
        # The client is made at once, so its discovery of the service is not on the clock of the switch.
        if "client" not in request:
            request["client"] = AsyncParameterClient(probe, "trigger_controller")
        client = request["client"]
        if ("future" in request or not client.services_are_ready()
                or max(probe.stamps.get("selftrig/measurement", [0])) < switch_at):
            return
        request["sent_after"] = max(probe.stamps["selftrig/measurement"])
        request["future"] = client.set_parameters([Parameter("period", value=0.1), Parameter("policy", value="periodic")])

    # At 5x the 8 s of sim time after the request leave the parameter service 1.6 s of wall time.
    result, probe, logs = _run_graph(tmp_path, {"policy": "tau_max", "problem_set": "tau_max=constant:0.3"},
                                     plant={"real_time_factor": 5.0}, during=switch)
    assert result.ok, f"{result.problems}\n" + "\n".join(f"--- {n}\n{t}" for n, t in logs.items())
    assert "future" in request, "the parameter service of trigger_controller was never ready"
    assert request["future"].done(), "the controller did not answer the parameter request before the run ended"
    answers = request["future"].result().results
    assert [answer.successful for answer in answers] == [True, True], answers
    transmissions = np.array(sorted(probe.stamps["selftrig/measurement"]))
    intervals = np.diff(transmissions) / NS_PER_S
    # tau_max until the request, then, from one decision on (how soon is a latency, not checked
    # here: make bench), the new period at every transmission.
    changed = np.flatnonzero(~np.isclose(intervals, 0.3, atol=1e-6))
    assert changed.size, "the schedule never changed"
    assert transmissions[changed[0]] >= request["sent_after"], (intervals, request["sent_after"])
    assert np.allclose(intervals[:changed[0]], 0.3, atol=1e-6), intervals[:changed[0]]
    assert np.allclose(intervals[changed[0]:], 0.1, atol=1e-6), intervals[changed[0]:]


def test_realtime_priority_prefixes_only_the_path_nodes_and_is_range_checked(tmp_path):
    from selftrig_ros.launcher import LaunchError, REALTIME_NODES

    graph = Graph(domain_id=DOMAIN_ID, log_dir=tmp_path, realtime_priority=30)
    for name in ("reference_generator", "plant_sim", "particle_filter", "trigger_controller"):
        command = graph.command(name)
        assert (command[:3] == ["chrt", "--fifo", "30"]) == (name in REALTIME_NODES), command
    assert Graph(domain_id=DOMAIN_ID, log_dir=tmp_path).command("particle_filter")[0] != "chrt"
    for bad in (-1, 100):
        with pytest.raises(LaunchError, match="realtime_priority"):
            Graph(domain_id=DOMAIN_ID, log_dir=tmp_path, realtime_priority=bad)


def test_realtime_priority_is_refused_with_the_reason_when_not_permitted(tmp_path, monkeypatch):
    import subprocess

    from selftrig_ros import launcher

    refused = subprocess.CompletedProcess(["chrt"], 1, "", "chrt: failed to set pid 0's policy: Operation not permitted")
    monkeypatch.setattr(launcher.subprocess, "run", lambda *args, **kwargs: refused)
    graph = Graph(domain_id=DOMAIN_ID, log_dir=tmp_path / "logs", realtime_priority=50)
    with pytest.raises(launcher.LaunchError, match="Operation not permitted.*CAP_SYS_NICE"):
        graph.start()
    assert not graph.processes and not (tmp_path / "logs").exists(), "nothing may start when refused"

    def missing(*args, **kwargs):
        raise FileNotFoundError("chrt")

    monkeypatch.setattr(launcher.subprocess, "run", missing)
    with pytest.raises(launcher.LaunchError, match="needs chrt"):
        graph.start()


def test_graph_with_the_path_nodes_under_sched_fifo(tmp_path):
    from selftrig_ros.launcher import LaunchError, check_realtime

    try:
        check_realtime(20)
    except LaunchError as exc:
        pytest.skip(str(exc))
    result, probe, logs = _run_graph(tmp_path, {"policy": "tau_max", "problem_set": "tau_max=mati"}, realtime_priority=20)
    _check_run(result, probe, logs)


def _node_process(name: str, tmp_path, *params: str):
    import subprocess

    from selftrig_ros.launcher import default_install, ros_environment

    log = open(tmp_path / f"{name}.log", "wb")
    command = [str(executable(name)), "--ros-args", *[a for p in params for a in ("-p", p)]]
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                            env=ros_environment(DOMAIN_ID + 1, default_install(), tmp_path))


def test_node_exits_0_on_sigterm(tmp_path):
    import signal

    process = _node_process("reference_generator", tmp_path, "use_sim_time:=true")
    try:
        with private_context(DOMAIN_ID + 1) as ctx:
            probe = Node("sigterm_probe", context=ctx)
            readiness = Readiness(probe)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(probe)
            wait_for(lambda: "/reference_generator" in readiness.declarations or process.poll() is not None, 30.0,
                     step=lambda: executor.spin_once(timeout_sec=0.05), what="the node's readiness declaration")
            executor.shutdown()
            probe.destroy_node()
        assert process.poll() is None, (tmp_path / "reference_generator.log").read_text()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=15.0) == 0
    finally:
        if process.poll() is None:
            process.kill()


def test_plant_exits_1_when_the_graph_never_comes_up(tmp_path):
    process = _node_process("plant_sim", tmp_path, "startup_timeout:=1.0")
    try:
        assert process.wait(timeout=30.0) == 1
    finally:
        if process.poll() is None:
            process.kill()
    assert "start-up timed out" in (tmp_path / "plant_sim.log").read_text()
