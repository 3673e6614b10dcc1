"""reference_generator: the virtual robot R2 (core.dynamics.reference) published on sim time.

Publishes ``reference/pose`` (PoseStamped, frame ``odom``: R2's exact pose) and
``reference/twist`` (TwistStamped, frame ``reference_link``: the true, disturbed w_p, linear.x =
v_r, angular.z = w_r) with the same stamp, at ``rate`` Hz of sim time: on every /clock message,
every grid sample up to that instant that is not out yet. The stamp is the grid instant
k / ``rate`` and the pose is exact at that stamp. The t = 0 sample is
published when the plant says ``go`` in the readiness handshake (nodes.readiness), i.e. when
every reader of the reference has matched; the plant holds the clock at 0 until it has it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from rosgraph_msgs.msg import Clock as ClockMsg

from selftrig_ros.core.dynamics.reference import ReferenceSchedule, ReferenceTrajectory
from selftrig_ros.nodes.messages import (GRID_STREAM_DEPTH, NS_PER_S, REFERENCE_FRAME, WORLD_FRAME, stamp_ns, to_stamp,
                                         topic_qos, yaw_to_quaternion)
from selftrig_ros.nodes.parameters import ConfiguredNode, ParameterError, param
from selftrig_ros.nodes.readiness import GO, RUNNING, Readiness
from selftrig_ros.nodes.runtime import run_node
from selftrig_ros.nodes.visualisation import TrailPublisher
from selftrig_ros.topics import CLOCK, REFERENCE_ODOM, REFERENCE_PATH, REFERENCE_POSE, REFERENCE_TWIST

_CASE = ReferenceSchedule.case_study()


@dataclass(frozen=True)
class ReferenceParams:
    rate: float = param(50.0, "publication rate [Hz of sim time]", low=0.1, high=1000.0)
    schedule_starts: tuple = param(_CASE.starts, "start times of the schedule segments [s]; first must be 0")
    schedule_v: tuple = param(tuple(v for v, _ in _CASE.velocities), "nominal v_r of each segment [m/s]")
    schedule_w: tuple = param(tuple(w for _, w in _CASE.velocities), "nominal w_r of each segment [rad/s]")
    seed: int = param(1, "seed of the disturbance draws", low=0, high=2**31 - 1)
    disturbance_half_width: tuple = param((0.15, 0.15), "half widths of the uniform disturbance of (v_r, w_r)")
    disturbance_period: float = param(0.5, "the disturbance is redrawn every this many sim seconds", low=1e-3, high=1e6)
    horizon: float = param(3600.0, "sim seconds covered by the trajectory (must exceed the run)", low=1.0, high=1e7)
    initial_pose: tuple = param((0.0, 0.0, 0.0), "R2's initial world pose (x [m], y [m], theta [rad])")
    odometry_every: int = param(5, "reference/odom (and reference/path) for viewers every this many samples "
                                "(0: none)", low=0, high=1_000_000)

    def __post_init__(self) -> None:
        if not (len(self.schedule_starts) == len(self.schedule_v) == len(self.schedule_w)):
            raise ParameterError(
                f"schedule_starts, schedule_v and schedule_w need equal lengths, got {len(self.schedule_starts)}, "
                f"{len(self.schedule_v)}, {len(self.schedule_w)}")
        if len(self.initial_pose) != 3:
            raise ParameterError(f"initial_pose needs (x, y, theta), got {self.initial_pose!r}")
        if len(self.disturbance_half_width) != 2:
            raise ParameterError(f"disturbance_half_width needs 2 values, got {self.disturbance_half_width!r}")

    def trajectory(self) -> ReferenceTrajectory:
        schedule = ReferenceSchedule(starts=self.schedule_starts,
                                     velocities=tuple(zip(self.schedule_v, self.schedule_w)))
        return ReferenceTrajectory(schedule=schedule, horizon=self.horizon, rng=np.random.default_rng(self.seed),
                                   disturbance_half_width=self.disturbance_half_width,
                                   disturbance_period=self.disturbance_period, initial_pose=self.initial_pose)


class ReferenceGenerator(ConfiguredNode):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("reference_generator", ReferenceParams, **node_kwargs)
        if not self.get_parameter("use_sim_time").value:
            raise ParameterError("parameter use_sim_time=false: reference_generator publishes the reference on "
                                 "sim time from t = 0 (plant_sim's /clock); on the wall clock the trajectory would "
                                 "start at the Unix epoch; set use_sim_time true")
        self._trajectory = self.config.trajectory()
        self._pose_pub = self.create_publisher(PoseStamped, REFERENCE_POSE,
                                               topic_qos(REFERENCE_POSE, GRID_STREAM_DEPTH))
        self._twist_pub = self.create_publisher(TwistStamped, REFERENCE_TWIST,
                                                topic_qos(REFERENCE_TWIST, GRID_STREAM_DEPTH))
        self._period_ns = round(NS_PER_S / self.config.rate)
        self._next_sample = 1  # index k of the next grid sample k * period to publish (0 is the initial one)
        # Driven by the /clock messages themselves, not by a sim-time timer: the plant holds sim
        # time at an instant (lockstep, the end of the run) until it has the sample of that
        # instant, and a timer due exactly then does not fire under every executor (rclpy's
        # EventsExecutor waited for the clock to pass the deadline: the plant's wait timed out).
        self.create_subscription(ClockMsg, CLOCK, self._on_clock, topic_qos(CLOCK, GRID_STREAM_DEPTH))
        self._trail = TrailPublisher(self, REFERENCE_ODOM, REFERENCE_PATH, REFERENCE_FRAME, self.config.odometry_every)
        self.readiness = Readiness(self, diagnostics=self.diagnostics, on_go=lambda: self.publish_sample(0))

    def check_parameters(self, config: ReferenceParams) -> None:
        try:
            config.trajectory()
        except ValueError as exc:
            raise ParameterError(f"invalid reference schedule: {exc}") from exc

    def _on_clock(self, msg: ClockMsg) -> None:
        self._publish_until(stamp_ns(msg.clock))

    def _publish_until(self, now: int) -> None:
        """Publish every sample of the sim-time grid k * period up to ``now`` [ns], each stamped with its instant.

        Stamped with the grid instant, not with the clock at the callback: a callback that runs
        late (the /clock moved on meanwhile) used to stamp the sample later, and the plant, which
        takes the newest sample younger than reference_max_age at a transmission, then took the
        sample of the previous tick as fresh, with the previous disturbance draw: the measured
        reference, hence tau_max and the whole run, depended on scheduling (test_graph saw 1 run
        in 5 diverge). A callback that missed ticks publishes them all, in order.
        """
        # Nothing before "go": a clock that already runs (a simulator's) must not send samples
        # to readers that have not matched yet; the samples owed since 0 follow "go" in order.
        if now <= 0 or self.readiness.coordinator_state not in (GO, RUNNING):
            return
        if now < (self._next_sample - 1) * self._period_ns:  # the clock went back: a restarted simulation
            self._next_sample = now // self._period_ns
        horizon_ns = self._trajectory.horizon * NS_PER_S
        while self._next_sample * self._period_ns <= now:
            t_ns = self._next_sample * self._period_ns
            if t_ns > horizon_ns:
                self.diagnostics.warn(f"sim time {t_ns / NS_PER_S:.1f} s is beyond horizon {self._trajectory.horizon} s")
                return
            self.publish_sample(t_ns)
            self._next_sample += 1

    def publish_sample(self, t_ns: int) -> None:
        """Publish R2's exact pose and true velocity at sim time ``t_ns`` [ns]."""
        t = t_ns / NS_PER_S
        pose = self._trajectory.pose(t)[0]
        velocity = self._trajectory.velocity(t)[0]
        stamp = to_stamp(t_ns)
        pose_msg = PoseStamped()
        pose_msg.header.stamp = stamp
        pose_msg.header.frame_id = WORLD_FRAME
        pose_msg.pose.position.x, pose_msg.pose.position.y = float(pose[0]), float(pose[1])
        (pose_msg.pose.orientation.x, pose_msg.pose.orientation.y, pose_msg.pose.orientation.z,
         pose_msg.pose.orientation.w) = yaw_to_quaternion(float(pose[2]))
        twist_msg = TwistStamped()
        twist_msg.header.stamp = stamp
        twist_msg.header.frame_id = REFERENCE_FRAME
        twist_msg.twist.linear.x, twist_msg.twist.angular.z = float(velocity[0]), float(velocity[1])
        # Twist first: a subscriber pairing the two by stamp then has both when the pose arrives.
        self._twist_pub.publish(twist_msg)
        self._pose_pub.publish(pose_msg)
        self.diagnostics.published(REFERENCE_POSE)
        self.diagnostics.published(REFERENCE_TWIST)
        self._trail.add(t_ns, pose, velocity, self.diagnostics)


def main(args=None) -> int:
    return run_node(ReferenceGenerator, args, hostable=True)


if __name__ == "__main__":
    raise SystemExit(main())
