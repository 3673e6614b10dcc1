"""Fault injection: kill -9 the particle filter, then the trigger controller, mid-run; restart them.

The graph runs as processes (selftrig_ros.launcher.Graph) with an in-test probe. For each victim:
SIGKILL once sim time passed a mark; with no estimate (or no controller) the plant gets no
command, so its watchdog must stop the robot ``watchdog_timeout`` after the first unanswered
transmission was due; the victim is then restarted with the same command line and the graph
must recover: commands resume, every later transmission is answered, and the plant finishes the
run (exit 0). Measured: watchdog reaction (sim time from the unanswered transmission to the
first robot/pose sample of the stopped robot), recovery (wall and sim time from the restart to
the first command after it). Long test (faults_long): figure benchmarks/faults/process_faults.png.
Fast test: the watchdog in-process, with fallback transmissions more frequent than its timeout.
"""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

import faultutil  # noqa: E402
from rosutil import executable, private_context, wait_for  # noqa: E402
from selftrig_ros.launcher import Graph, NodeProcess, ros_environment  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, contract_class, stamp_ns, to_stamp, topic_qos  # noqa: E402
from selftrig_ros.nodes.readiness import Readiness  # noqa: E402


DOMAIN_ID = 78
DURATION = 30.0
WATCHDOG_S = 0.5
KILL_AT_S = {"particle_filter": 6.0, "trigger_controller": 16.0}


PROBE_NAME = "fault_probe"


class Probe(Node):
    def __init__(self, ctx) -> None:
        super().__init__(PROBE_NAME, context=ctx)
        self.clock_ns = 0
        self.commands: list[tuple[int, float]] = []      # (stamp, wall time received)
        self.transmissions: list[int] = []               # measurement or lost stamps
        self.poses: list[tuple[int, float, float]] = []  # (stamp, x, y)
        self.create_subscription(ClockMsg, "/clock", lambda m: setattr(self, "clock_ns", stamp_ns(m.clock)), 10)
        self.create_subscription(TwistStamped, "cmd_vel", lambda m: self.commands.append(
            (stamp_ns(m.header.stamp), time.monotonic())), topic_qos("cmd_vel", 1000))
        for topic, cls in (("selftrig/measurement", Vector3Stamped), ("selftrig/transmission_lost", Header)):
            self.create_subscription(cls, topic, lambda m: self.transmissions.append(
                stamp_ns((m if isinstance(m, Header) else m.header).stamp)), topic_qos(topic, 1000))
        self.create_subscription(PoseStamped, "robot/pose", lambda m: self.poses.append(
            (stamp_ns(m.header.stamp), m.pose.position.x, m.pose.position.y)), topic_qos("robot/pose", 1000))

    def stopped_since(self, after_ns: int) -> int | None:
        """Stamp of the first pose after ``after_ns`` from which the robot stood still (3 samples)."""
        poses = [p for p in self.poses if p[0] > after_ns]
        for k in range(len(poses) - 3):
            if all(poses[k + j][1:] == poses[k][1:] for j in (1, 2, 3)):
                return poses[k][0]
        return None


def _kill_and_restart(graph: Graph, probe: Probe, spin, name: str) -> dict:
    wait_for(lambda: probe.clock_ns >= KILL_AT_S[name] * NS_PER_S, 120.0, step=spin, what=f"sim time to kill {name}")
    victim = graph.processes[name].process
    kill_sim_ns, kill_wall = probe.clock_ns, time.monotonic()
    victim.send_signal(signal.SIGKILL)
    victim.wait(timeout=10)

    def first_unanswered() -> int | None:
        # The first transmission after the kill that no command answers: the watchdog runs from it.
        # The set of answers is read afresh: the probe's clock lags the plant's, so a transmission
        # stamped after kill_sim_ns may have been answered before the kill, its command still in flight.
        answered = {stamp for stamp, _ in probe.commands}
        return min((t for t in probe.transmissions if t > kill_sim_ns and t not in answered), default=None)

    wait_for(lambda: first_unanswered() is not None and probe.stopped_since(first_unanswered()) is not None, 60.0,
             step=spin, what="the watchdog to stop the robot")
    stop_wall = time.monotonic()
    # Every command for the transmissions before the stop has arrived by now (the plant stopped
    # the robot because none came for watchdog_timeout), so this is the transmission it ran from.
    due_ns = first_unanswered()
    stop_ns = probe.stopped_since(due_ns)
    # Restart with the same command line, as a supervisor (systemd, ros2 launch respawn) would.
    log_path = graph.log_dir / f"{name}.restarted.log"
    env = ros_environment(graph.domain_id, graph.install, graph.log_dir)
    with open(log_path, "wb") as log:
        process = subprocess.Popen(graph.command(name), stdout=log, stderr=subprocess.STDOUT, env=env,
                                   stdin=subprocess.DEVNULL, start_new_session=True)
    graph.processes[name] = NodeProcess(name, process, log_path)
    restart_wall, restart_sim_ns = time.monotonic(), probe.clock_ns
    wait_for(lambda: any(stamp > stop_ns for stamp, _ in probe.commands), 60.0, step=spin,
             what=f"a command after restarting {name}")
    first_stamp, first_wall = min((c for c in probe.commands if c[0] > stop_ns), key=lambda c: c[0])
    return {"victim": name, "kill_sim_s": kill_sim_ns / NS_PER_S, "unanswered_transmission_s": due_ns / NS_PER_S,
            "watchdog_stop_observed_s": stop_ns / NS_PER_S,
            "watchdog_reaction_sim_s": (stop_ns - due_ns) / NS_PER_S,
            "kill_to_stop_wall_s": stop_wall - kill_wall,
            "recovery_wall_s": first_wall - restart_wall,
            "recovery_sim_s": (first_stamp - restart_sim_ns) / NS_PER_S,
            "outage_sim_s": (first_stamp - kill_sim_ns) / NS_PER_S,
            "first_command_after_restart_s": first_stamp / NS_PER_S}


def _figure(rows: list[dict]):
    def draw(axes):
        labels = [row["victim"] for row in rows]
        x = np.arange(len(rows))
        axes[0].bar(x - 0.2, [r["recovery_wall_s"] for r in rows], 0.4, label="restart -> next command (wall s)")
        axes[0].bar(x + 0.2, [r["recovery_sim_s"] for r in rows], 0.4, label="restart -> next command (sim s)")
        axes[0].set_xticks(x, labels)
        axes[0].set_ylabel("seconds")
        axes[0].set_title("recovery after kill -9 and restart", fontsize=9)
        axes[0].legend(fontsize=8)
        axes[1].bar(x, [r["watchdog_reaction_sim_s"] for r in rows], 0.5, label="observed stop (robot/pose, 50 Hz)")
        axes[1].axhline(WATCHDOG_S, color="k", ls="--", lw=0.8, label=f"watchdog_timeout = {WATCHDOG_S} s")
        axes[1].set_xticks(x, labels)
        axes[1].set_ylabel("sim seconds after the unanswered transmission")
        axes[1].set_title("watchdog reaction", fontsize=9)
        axes[1].legend(fontsize=8)

    faultutil.figure(faultutil.CAMPAIGN_DIR / "process_faults.png", draw, ncols=2, width=5.5)


@pytest.mark.faults_long
@pytest.mark.graph
def test_kill_9_filter_then_controller_and_restart(tmp_path):
    for name in ("plant_sim", "reference_generator", "particle_filter", "trigger_controller"):
        executable(name)
    overrides = {"plant_sim": {"duration": DURATION, "real_time_factor": 5.0, "lockstep_timeout": 0.3, "watchdog_timeout": WATCHDOG_S},
                 "trigger_controller": dict(faultutil.CONTROLLER)}
    rows = []
    with private_context(DOMAIN_ID) as ctx:
        probe = Probe(ctx)
        readiness = Readiness(probe)  # noqa: F841 (kept for the run: the plant waits for it)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(probe)
        spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
        graph = Graph(domain_id=DOMAIN_ID, log_dir=tmp_path / "logs", overrides=overrides, observers=(PROBE_NAME,))
        try:
            graph.start()
            for victim in ("particle_filter", "trigger_controller"):
                rows.append(_kill_and_restart(graph, probe, spin, victim))
            plant = graph.processes["plant_sim"].process
            wait_for(lambda: plant.poll() is not None, 180.0, step=spin, what="the end of the run")
            for _ in range(20):
                executor.spin_once(timeout_sec=0.01)
            result = graph.wait(timeout=5.0)
        finally:
            graph.stop()
            executor.shutdown()
            probe.destroy_node()
    logs = "\n".join(f"--- {n}\n{p.log_tail()}" for n, p in graph.processes.items())
    assert result.ok, f"{result.problems} {result.returncodes}\n{logs}"
    faultutil.write_results(faultutil.CAMPAIGN_DIR, "process_faults", {"rows": rows, "watchdog_timeout_s": WATCHDOG_S})
    _figure(rows)
    answered = {stamp for stamp, _ in probe.commands}
    for row in rows:
        # The plant stops the robot exactly watchdog_timeout after the due command; robot/pose
        # shows it at the next 20 ms grid sample.
        assert WATCHDOG_S - 1e-9 <= row["watchdog_reaction_sim_s"] <= WATCHDOG_S + 0.02 + 1e-9, row
        assert row["recovery_wall_s"] < 30.0, row
    # After the last recovery every transmission is answered by a command with its stamp.
    after = [t for t in probe.transmissions if t > rows[-1]["first_command_after_restart_s"] * NS_PER_S]
    assert len(after) > 20 and all(t in answered for t in after), "transmissions without a command after recovery"


class _AnswersThenFalls(Probe):
    """Publishes the reference sample and the initial schedule, answers ``answers`` transmissions."""

    def __init__(self, ctx, answers: int) -> None:
        super().__init__(ctx)
        self.answers = answers
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", topic_qos("cmd_vel"))
        self.schedule_pub = self.create_publisher(Header, "selftrig/next_transmission",
                                                  topic_qos("selftrig/next_transmission"))
        self.reference = {t: self.create_publisher(contract_class(t), t, topic_qos(t))
                          for t in ("reference/pose", "reference/twist")}
        self.create_subscription(TwistStamped, "selftrig/reference_measurement", lambda _m: None,
                                 topic_qos("selftrig/reference_measurement"))
        self.create_subscription(Vector3Stamped, "selftrig/measurement", self.answer, topic_qos("selftrig/measurement"))
        # It stands in for the generator and the controller: on "go" it sends their start-up samples.
        self.readiness = Readiness(self, on_go=self.publish_startup_samples)

    def publish_startup_samples(self) -> None:
        for topic, publisher in self.reference.items():
            publisher.publish(faultutil.valid_message(topic, 0))
        self.schedule_pub.publish(Header(stamp=to_stamp(0)))

    def answer(self, msg) -> None:
        if self.answers <= 0:
            return
        self.answers -= 1
        stamp = stamp_ns(msg.header.stamp)
        cmd = faultutil.valid_message("cmd_vel", stamp)
        self.cmd_pub.publish(cmd)
        self.schedule_pub.publish(Header(stamp=to_stamp(stamp + NS_PER_S // 5)))


def test_watchdog_is_not_postponed_by_fallback_transmissions():
    from rclpy.parameter import Parameter

    from selftrig_ros.nodes.plant_sim import PlantSim

    with private_context(DOMAIN_ID + 1) as ctx:
        plant = PlantSim(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in dict(
            duration=100.0, real_time_factor=10.0, reference_max_age=0.0, lockstep_timeout=0.02, fallback_interval=0.1,
            watchdog_timeout=WATCHDOG_S, startup_timeout=20.0, participants=[PROBE_NAME]).items()])
        fake = _AnswersThenFalls(ctx, answers=3)
        executor = SingleThreadedExecutor(context=ctx)
        for node in (plant, fake):
            executor.add_node(node)
        spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
        try:
            wait_for(lambda: plant.phase != "startup", 20.0, step=spin, what="plant start-up")
            wait_for(lambda: plant.robots[0].watchdog_stopped, 30.0, step=spin, what="the watchdog")
            due = plant.robots[0].transmissions[3][0]  # the first transmission nobody answered
            wait_for(lambda: fake.stopped_since(due) is not None, 30.0, step=spin, what="robot/pose of the stop")
            assert WATCHDOG_S * NS_PER_S <= fake.stopped_since(due) - due <= (WATCHDOG_S + 0.02) * NS_PER_S
            assert sum(1 for t, scheduled in plant.robots[0].transmissions if t > due and not scheduled) >= 4, \
                "fallback transmissions came more often than the watchdog timeout"
            assert plant.diagnostics.counters["watchdog_stops"] == 1
        finally:
            executor.shutdown()
            plant.destroy_node()
            fake.destroy_node()
