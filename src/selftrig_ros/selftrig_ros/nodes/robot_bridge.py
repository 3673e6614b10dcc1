"""robot_bridge: the self-triggered sensor gate for any robot that publishes nav_msgs/Odometry.

In place of plant_sim (which simulates R1 and owns sim time), the bridge connects the filter and
the controller to a robot it does not simulate: a real base, Gazebo, or any other simulator.

Inputs
------
``odom_topic`` (nav_msgs/Odometry): the robot's pose in the world frame and its body twist
(linear.x = v, angular.z = w), e.g. a diff_drive_controller's ``~/odom``; reference/pose and
reference/twist (the reference generator); cmd_vel and selftrig/next_transmission (the
controller).

Outputs
-------
At each transmission instant t_i: selftrig/measurement (y = x, the tracking error of the
robot's pose against R2 in the robot's body frame, both extrapolated exactly to t_i along their
arcs from their latest samples) and selftrig/reference_measurement (w_hat_p = the latest
reference twist), both stamped t_i. Every cmd_vel of the controller goes on to the robot at once
as geometry_msgs/TwistStamped on ``robot_cmd_topic`` (stamp = now, frame_id ``base_link``), the
message Jazzy's diff_drive_controller takes on ``~/cmd_vel``.

Time and schedule
-----------------
The bridge does not own the clock: with ``use_sim_time`` the simulator's /clock, otherwise the
wall clock. It coordinates the start (nodes.readiness) like plant_sim: when every participant is
matched it says ``go``, waits for the reference sample and the initial schedule and transmits at
once (t_0 = the clock then). t_{i+1} is the controller's schedule after t_i, or
``fallback_interval`` after t_i when none came. Nothing waits for the controller (a real robot
does not stop): a late answer is a late command, counted as ``late_schedules``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.timer import Timer
from std_msgs.msg import Header

from selftrig_ros.core.dynamics.model import advance_pose, tracking_error
from selftrig_ros.nodes.gate import RECEIVER_MAX_FUTURE_HELP, RECEIVER_MAX_FUTURE_S, MessageGate
from selftrig_ros.nodes.messages import (NS_PER_S, REFERENCE_FRAME, ROBOT_FRAME, WORLD_FRAME, ReferencePairs,
                                         pose_values, quaternion_to_yaw, to_stamp, topic_qos, twist_values)
from selftrig_ros.nodes.parameters import ConfiguredNode, ParameterError, param
from selftrig_ros.nodes.readiness import GO, RUNNING, Readiness
from selftrig_ros.nodes.runtime import run_node
from selftrig_ros.topics import (CMD_VEL, MEASUREMENT, NEXT_TRANSMISSION, REFERENCE_MEASUREMENT, REFERENCE_POSE,
                                 REFERENCE_TWIST)

#: Wall period of the start-up check [s].
STARTUP_PERIOD = 0.05


@dataclass(frozen=True)
class BridgeParams:
    odom_topic: str = param("odom", "the robot's nav_msgs/Odometry (pose in the world frame, body twist)")
    robot_cmd_topic: str = param("diff_drive_controller/cmd_vel", "where the robot takes TwistStamped commands")
    odom_max_age: float = param(0.5, "transmit only with an odometry sample at most this old [s]; otherwise "
                                "skip and count stale_odometry", low=1e-3, high=60.0)
    fallback_interval: float = param(0.1, "transmit this long after the previous transmission when no schedule "
                                     "arrived [s]", low=1e-3, high=100.0, read_only=False)
    participants: tuple = param(("reference_generator", "particle_filter", "trigger_controller"),
                                "nodes whose readiness the start waits for (names in this namespace or fully "
                                "qualified); add the robot's odometry publisher when it takes part")
    startup_timeout: float = param(180.0, "wall seconds to wait for the graph at the start", low=0.1, high=3600.0)
    max_age: float = param(5.0, "reject received stamps older than this [s] (0: no check)", low=0.0, high=1e6)
    max_future: float = param(RECEIVER_MAX_FUTURE_S, RECEIVER_MAX_FUTURE_HELP, low=0.0, high=1e6)

    def __post_init__(self) -> None:
        for name in ("odom_topic", "robot_cmd_topic"):
            if not getattr(self, name).strip():
                raise ParameterError(f"parameter {name} must name a topic, got ''")


class RobotBridge(ConfiguredNode):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("robot_bridge", BridgeParams, **node_kwargs)
        cfg = self.config
        self._gate = MessageGate(self, self.diagnostics, max_future=cfg.max_future, max_age=cfg.max_age)
        self._references = ReferencePairs()
        self._odometry: tuple[int, np.ndarray, np.ndarray] | None = None  # (stamp, pose (3,), twist (2,))
        self._startup_schedule = False
        self._last_tx: int | None = None
        self._schedule: int | None = None  # the controller's latest t_{i+1} > t_i
        self.transmissions: list[tuple[int, bool]] = []  # (t_i [ns], scheduled by the controller?)
        self._startup_deadline = time.monotonic() + cfg.startup_timeout
        self._meas_pub = self.create_publisher(Vector3Stamped, MEASUREMENT, topic_qos(MEASUREMENT))
        self._ref_meas_pub = self.create_publisher(TwistStamped, REFERENCE_MEASUREMENT,
                                                   topic_qos(REFERENCE_MEASUREMENT))
        self._robot_cmd_pub = self.create_publisher(TwistStamped, cfg.robot_cmd_topic, 10)
        self.create_subscription(Odometry, cfg.odom_topic, self._on_odometry, 10)
        self.create_subscription(PoseStamped, REFERENCE_POSE, self._on_reference_pose, topic_qos(REFERENCE_POSE))
        self.create_subscription(TwistStamped, REFERENCE_TWIST, self._on_reference_twist, topic_qos(REFERENCE_TWIST))
        self.create_subscription(TwistStamped, CMD_VEL, self._on_cmd, topic_qos(CMD_VEL))
        schedule_qos = topic_qos(NEXT_TRANSMISSION)
        schedule_qos.depth = 10  # as in plant_sim: a second sample must not replace the controller's unseen
        self.create_subscription(Header, NEXT_TRANSMISSION, self._on_schedule, schedule_qos)
        # The start-up check on the steady clock (a simulator's clock may not run yet); the
        # transmissions on one timer of the node clock (sim or wall), re-armed at each event.
        self._startup_timer = self.create_timer(STARTUP_PERIOD, self._startup,
                                                clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer: Timer | None = None  # created when the run starts
        self.readiness = Readiness(self, diagnostics=self.diagnostics, coordinator=True)

    # ------------------------------------------------------------------ subscriptions

    def _on_odometry(self, msg: Odometry) -> None:
        pose, twist = msg.pose.pose, msg.twist.twist
        stamp = self._gate.accept(self.config.odom_topic, msg.header, pose_values(pose) + twist_values(twist), None)
        if stamp is not None:
            self._odometry = (stamp, np.array([pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation)]),
                              np.array([twist.linear.x, twist.angular.z]))

    def _on_reference_pose(self, msg: PoseStamped) -> None:
        stamp = self._gate.accept(REFERENCE_POSE, msg.header, pose_values(msg.pose), WORLD_FRAME)
        if stamp is not None:
            pose = msg.pose
            self._references.add(stamp, pose=np.array([pose.position.x, pose.position.y,
                                                       quaternion_to_yaw(pose.orientation)]))

    def _on_reference_twist(self, msg: TwistStamped) -> None:
        stamp = self._gate.accept(REFERENCE_TWIST, msg.header, twist_values(msg.twist), REFERENCE_FRAME)
        if stamp is not None:
            self._references.add(stamp, twist=np.array([msg.twist.linear.x, msg.twist.angular.z]))

    def _on_cmd(self, msg: TwistStamped) -> None:
        if self._gate.accept(CMD_VEL, msg.header, twist_values(msg.twist), ROBOT_FRAME) is None:
            return
        out = TwistStamped()
        out.header.stamp = self.get_clock().now().to_msg()
        out.header.frame_id = ROBOT_FRAME
        out.twist = msg.twist
        self._robot_cmd_pub.publish(out)
        self.diagnostics.published(self.config.robot_cmd_topic)

    def _on_schedule(self, msg: Header) -> None:
        stamp = self._gate.accept(NEXT_TRANSMISSION, msg, (), None, allow_future=True)
        if stamp is None:
            return
        if self.readiness.state != RUNNING:
            self._startup_schedule = self._startup_schedule or stamp == 0
            return
        if self._last_tx is not None and stamp <= self._last_tx:
            self._gate.reject(NEXT_TRANSMISSION, "not_after_last_transmission", f"stamp {stamp / NS_PER_S:.6f} s")
            return
        self._schedule = stamp
        self._arm(stamp)

    # ------------------------------------------------------------------ schedule

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _arm(self, at_ns: int) -> None:
        """Fire :meth:`_tick` at clock time ``at_ns`` (at once when it has passed)."""
        assert self._timer is not None, "armed before the run started"
        self._timer.timer_period_ns = max(at_ns - self._now(), 1)
        self._timer.reset()

    def _tick(self) -> None:
        assert self._last_tx is not None, "the run starts with a transmission"
        now = self._now()
        due = self._schedule if self._schedule is not None else self._last_tx + round(
            self.config.fallback_interval * NS_PER_S)
        if now < due:
            self._arm(due)  # a clock that jumped back, or an early wake-up
            return
        if self._schedule is not None and now > self._schedule:
            self.diagnostics.count("late_schedules")
        self._transmit(now, scheduled=self._schedule is not None)

    def _startup(self) -> None:
        readiness = self.readiness
        missing = readiness.go_when_matched(self.config.participants)
        if readiness.state == GO:
            for ready, what in ((self._references.latest is not None, "the reference sample"),
                                (self._startup_schedule, "the controller's initial schedule"),
                                (self._odometry is not None, f"odometry on {self.config.odom_topic}")):
                if not ready:
                    missing.append(what)
            if not missing:
                readiness.set_state(RUNNING)
                self._startup_timer.cancel()
                self.get_logger().info("graph ready: transmitting")
                self._timer = self.create_timer(self.config.fallback_interval, self._tick)
                self._transmit(self._now(), scheduled=True)
                return
        self.diagnostics.set_status("waiting_for", "; ".join(missing))
        if time.monotonic() > self._startup_deadline:
            raise ParameterError(f"start-up timed out after {self.config.startup_timeout:g} s waiting for "
                                 + "; ".join(missing))

    def _transmit(self, t_i: int, *, scheduled: bool) -> None:
        self._last_tx, self._schedule = t_i, None
        self._arm(t_i + round(self.config.fallback_interval * NS_PER_S))
        assert self._odometry is not None and self._references.latest is not None, "start-up waits for both"
        odom_stamp, robot_pose, robot_twist = self._odometry
        if (t_i - odom_stamp) > self.config.odom_max_age * NS_PER_S:
            self.diagnostics.count("stale_odometry")
            self.diagnostics.throttled_warning("stale_odometry", f"odometry is {(t_i - odom_stamp) / NS_PER_S:.3f} s "
                                               f"old at t = {t_i / NS_PER_S:.3f} s: transmission skipped")
            return
        ref_stamp, ref_pose, ref_twist = self._references.latest
        robot = advance_pose(robot_pose[None, :], robot_twist[None, :], np.array([(t_i - odom_stamp) / NS_PER_S]))
        reference = advance_pose(ref_pose[None, :], ref_twist[None, :], np.array([(t_i - ref_stamp) / NS_PER_S]))
        x = tracking_error(robot, reference)[0]
        stamp = to_stamp(t_i)
        measurement = Vector3Stamped()
        measurement.header.stamp, measurement.header.frame_id = stamp, ROBOT_FRAME
        measurement.vector.x, measurement.vector.y, measurement.vector.z = (float(v) for v in x)
        self._meas_pub.publish(measurement)
        ref = TwistStamped()
        ref.header.stamp, ref.header.frame_id = stamp, REFERENCE_FRAME
        ref.twist.linear.x, ref.twist.angular.z = float(ref_twist[0]), float(ref_twist[1])
        self._ref_meas_pub.publish(ref)
        self.transmissions.append((t_i, scheduled))
        self.diagnostics.count("transmissions")
        if not scheduled:
            self.diagnostics.count("fallback_transmissions")
        for topic in (MEASUREMENT, REFERENCE_MEASUREMENT):
            self.diagnostics.published(topic)


def main(args=None) -> int:
    return run_node(RobotBridge, args)


if __name__ == "__main__":
    raise SystemExit(main())
