"""robot_bridge against a robot it does not know: an independent unicycle in the test process.

The "other robot" is written here, not taken from plant_sim or core.dynamics.model: it owns /clock (as a
simulator does), integrates x' = v cos th, y' = v sin th, th' = w with classical RK4 between
its own clock ticks, publishes nav_msgs/Odometry and takes TwistStamped on
diff_drive_controller/cmd_vel. Like a simulator started paused, it holds its clock at 0 (still
publishing the clock and its odometry) until the bridge reports the run started. Against it run the real reference_generator, particle_filter,
trigger_controller and robot_bridge processes. Checks: the robot follows the reference, every
transmission after the first answers the schedule the controller sent (never before it, and at the
scheduled instant within one clock tick at the median: nothing is in lockstep here), every command reaches the robot as TwistStamped in
base_link, and every node exits 0.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import TwistStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from rosutil import executable, private_context  # noqa: E402
from selftrig_ros.launcher import Graph  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, stamp_ns, to_stamp, topic_qos  # noqa: E402
from selftrig_ros.nodes.readiness import RUNNING, Readiness  # noqa: E402
from selftrig_ros.nodes.robot_bridge import BridgeParams  # noqa: E402

pytestmark = pytest.mark.graph

DOMAIN_ID = 130
NODES = ("reference_generator", "particle_filter", "trigger_controller", "robot_bridge")
DURATION_S = 6.0
# Sim seconds per wall second. Nothing waits for the controller here (a real robot does not), so
# a transmission is on its schedule only when the answer comes within the bridge's fallback
# interval (0.1 s of sim) and inside the checked tolerance (3 clock ticks): a slow clock gives the
# answer 200 ms and 60 ms of wall time for those, about 40 and 12 times its latency here.
RATE = 0.5
CLOCK_STEP_NS = 10_000_000
FALLBACK_INTERVAL_NS = round(BridgeParams().fallback_interval * NS_PER_S)  # the bridge's default
ODOM_EVERY = 2  # clock ticks


class OtherRobot(Node):
    """A unicycle with its own integrator and its own clock (the simulator's role)."""

    def __init__(self, ctx, initial=(0.0, -0.5, 0.0)) -> None:
        super().__init__("other_robot", context=ctx)
        self.state = np.array(initial, dtype=np.float64)
        self.command = (0.0, 0.0)
        self.commands: list[TwistStamped] = []
        self.t_ns = 0
        self._ticks = 0
        self._wall = time.monotonic()
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", 10)
        self._odom_pub = self.create_publisher(Odometry, "odom", 10)
        self.create_subscription(TwistStamped, "diff_drive_controller/cmd_vel", self._on_command, 100)
        self.create_timer(0.002, self._step, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.readiness = Readiness(self)
        self._paused_ticks = 0

    def _on_command(self, msg: TwistStamped) -> None:
        self.commands.append(msg)
        self.command = (msg.twist.linear.x, msg.twist.angular.z)

    @staticmethod
    def _derivative(state: np.ndarray, v: float, w: float) -> np.ndarray:
        return np.array([v * math.cos(state[2]), v * math.sin(state[2]), w])

    def _step(self) -> None:
        now = time.monotonic()
        if self.readiness.coordinator_state != RUNNING:  # paused: the clock and the pose at 0
            self._wall = now
            self._paused_ticks += 1
            if self._paused_ticks % 25 == 0:
                self._clock_pub.publish(ClockMsg(clock=to_stamp(0)))
                self._publish_odometry(0.0, 0.0)
            return
        while (now - self._wall) * RATE * NS_PER_S >= CLOCK_STEP_NS:
            self._wall += CLOCK_STEP_NS / (RATE * NS_PER_S)
            h, (v, w) = CLOCK_STEP_NS / NS_PER_S, self.command
            k1 = self._derivative(self.state, v, w)
            k2 = self._derivative(self.state + 0.5 * h * k1, v, w)
            k3 = self._derivative(self.state + 0.5 * h * k2, v, w)
            k4 = self._derivative(self.state + h * k3, v, w)
            self.state = self.state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.t_ns += CLOCK_STEP_NS
            self._ticks += 1
            self._clock_pub.publish(ClockMsg(clock=to_stamp(self.t_ns)))
            if self._ticks % ODOM_EVERY == 0:
                self._publish_odometry(v, w)

    def _publish_odometry(self, v: float, w: float) -> None:
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = to_stamp(self.t_ns), "odom", "base_link"
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(self.state[0]), float(self.state[1])
        odom.pose.pose.orientation.z = math.sin(0.5 * self.state[2])
        odom.pose.pose.orientation.w = math.cos(0.5 * self.state[2])
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = float(v), float(w)
        self._odom_pub.publish(odom)


def test_the_bridge_closes_the_loop_around_an_independent_odometry_robot(tmp_path):
    for name in NODES:
        executable(name)
    overrides = {"trigger_controller": {"policy": "tau_max", "problem_set": "tau_max=mati"}}
    with private_context(DOMAIN_ID) as ctx:
        robot = OtherRobot(ctx)
        probe = Node("bridge_probe", context=ctx)
        measurements: list[Vector3Stamped] = []
        schedules: list[int] = []
        probe.create_subscription(Vector3Stamped, "selftrig/measurement", measurements.append, 1000)
        schedule_qos = topic_qos("selftrig/next_transmission")
        schedule_qos.depth = 1000
        probe.create_subscription(Header, "selftrig/next_transmission", lambda m: schedules.append(stamp_ns(m.stamp)),
                                  schedule_qos)
        probe_readiness = Readiness(probe)  # noqa: F841 (the bridge waits for it)
        executor = SingleThreadedExecutor(context=ctx)
        for node in (robot, probe):
            executor.add_node(node)
        graph = Graph(domain_id=DOMAIN_ID, log_dir=tmp_path / "logs", nodes=NODES, overrides=overrides,
                      observers=("other_robot", "bridge_probe"))
        try:
            graph.start()
            deadline = time.monotonic() + 90.0
            while robot.t_ns < DURATION_S * NS_PER_S:
                assert time.monotonic() < deadline, "the run did not reach its duration"
                assert all(p.process.poll() is None for p in graph.processes.values()), \
                    {n: p.log_tail() for n, p in graph.processes.items()}
                executor.spin_once(timeout_sec=0.002)
        finally:
            graph.stop()
            codes = {name: p.process.returncode for name, p in graph.processes.items()}
            executor.shutdown()
            robot.destroy_node()
            probe.destroy_node()
    logs = {n: p.log_tail() for n, p in graph.processes.items()}
    assert all(code == 0 for code in codes.values()), (codes, logs)
    stamps = [stamp_ns(m.header.stamp) for m in measurements]
    assert stamps[0] == 0 and len(stamps) >= DURATION_S / 1.3, stamps
    assert stamps == sorted(stamps)
    # After the first, each transmission answers the controller's schedule after the previous one:
    # never before it (a fallback transmission would be) and before the fallback interval after it.
    # How late is a wall-clock latency of two processes (this robot's clock and the bridge's
    # wake-up) on a shared machine: nothing is in lockstep here, so one descheduling of either
    # beside a loaded CI machine made a transmission 3.8 ticks late (session 18). So the tick
    # bound holds for the median, not for every transmission.
    scheduled = sorted(set(s for s in schedules if s > 0))
    lateness = []
    for previous, current in zip(stamps[:-1], stamps[1:]):
        due = next(s for s in scheduled if s > previous)
        assert 0 <= current - due < FALLBACK_INTERVAL_NS, (previous / NS_PER_S, current / NS_PER_S, due / NS_PER_S)
        lateness.append(current - due)
    assert np.median(lateness) <= CLOCK_STEP_NS, np.array(lateness) / CLOCK_STEP_NS
    # Every command reached the robot, as TwistStamped in base_link.
    assert len(robot.commands) >= len(stamps) - 1
    assert all(c.header.frame_id == "base_link" for c in robot.commands)
    # The robot follows the reference: the error shrinks from the initial 0.5 m.
    first, last = (np.hypot(m.vector.x, m.vector.y) for m in (measurements[0], measurements[-1]))
    assert first > 0.3 and last < 0.25, (first, last)
