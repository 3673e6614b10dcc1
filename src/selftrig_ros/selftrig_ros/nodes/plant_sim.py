"""plant_sim: owns sim time, integrates robot R1 exactly and hosts the sensor.

Time
----
Sim time is an integer number of nanoseconds advanced by a steady (wall) timer: every tick adds
``real_time_factor`` times the elapsed wall time, capped at ``max_step``. The tick sleeps until
the wall time of the next event (no shorter than ``tick_period``, no longer than ``max_step``)
and a lockstep wait ends in the callback that completes it: the plant does not poll, because
every wake-up of a Python node costs a fraction of a millisecond of the two cores that the
filter and the controller need at a transmission. Between events R1 moves on an exact arc
(core.model.advance_pose), so results do not depend on the tick. Events: the
/clock grid (``clock_rate``), the robot/pose grid (``pose_rate``), transmission instants, the
watchdog deadline and ``duration``. /clock keeps to its grid (each instant once) and is not
published at transmission instants: a measurement is on the latency path to cmd_vel, and a
receiver that handles a clock tick first makes it wait (about 0.6 ms per rclpy wake-up here).
A receiver therefore sees a measurement up to one clock period (1 / ``clock_rate``, at most
0.05 s: the range of ``clock_rate``) before its clock reaches the stamp, which the nodes'
default ``max_future`` of 0.05 s admits. The one exception is the lockstep wait for a fresh
reference sample, which publishes /clock at t_i so that the generator's sim-time timer fires.

Start-up handshake
------------------
The plant coordinates the readiness handshake (nodes.readiness): it holds the clock at 0 until
every node named in ``participants`` (the graph nodes, plus the recorder or an observer when
there is one) has declared its endpoints and matched every peer that reads or writes its topics.
It then says ``go``; the reference generator publishes its t = 0 sample and the controller its
initial latched schedule (selftrig/next_transmission, stamp 0), and sim time starts when the
plant has both. ``startup_timeout`` (wall) bounds the whole wait; expiry is a start-up error
(exit 1) naming what is missing. The first transmission is at t = 0.

Transmissions and lockstep
--------------------------
At a transmission instant t_i (the latest schedule with stamp > t_{i-1}; ``fallback_interval``
after t_{i-1} when none came) the sensor samples y_hat and w_hat_p with R2 extrapolated from the
latest reference sample along its arc (core.model.advance_pose with the latest twist). It
publishes selftrig/measurement and selftrig/reference_measurement (same stamp t_i), or, when the
link drops the transmission (``drop_probability``), selftrig/transmission_lost (Header, stamp
t_i: the receiver's deadline expiry, reported deterministically). Ground truth x goes to
selftrig/true_error (Vector3Stamped, frame base_link, z = x3) in both cases.
With ``lockstep`` (default) sim time stops at t_i: first until a reference sample newer than
t_i - ``reference_max_age`` arrived (so R2 is extrapolated from the sample of the latest
generator tick), then until cmd_vel stamped t_i and a schedule stamped > t_i arrived; each wait
is bounded by ``lockstep_timeout`` wall seconds (expiry is counted). The command then applies
from t_i exactly. Without lockstep, time runs on and a command applies from the sim time at which
it arrives (the sim-time delay grows with the real-time factor).

Watchdog
--------
The command answering t_i is due at t_i. When no command answered t_i or any later transmission
by t_i + ``watchdog_timeout`` the robot stops (u = 0, counter ``watchdog_stops``) until the next
command. The deadline runs from the *first* unanswered transmission: the fallback transmissions
that follow it (every ``fallback_interval``, usually shorter than the timeout) do not postpone it.

End of run
----------
At ``duration`` the plant publishes a final /clock and robot/pose, waits (bounded) until they are
acknowledged and ends with exit code 0; the launcher then stops the other nodes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from selftrig_ros.core.config import NoiseModel
from selftrig_ros.core.model import advance_pose, tracking_error
from selftrig_ros.core.sensor import Sensor
from selftrig_ros.nodes.gate import MessageGate
from selftrig_ros.nodes.messages import (
    GRID_STREAM_DEPTH,
    NS_PER_S,
    REFERENCE_FRAME,
    ROBOT_FRAME,
    WORLD_FRAME,
    ReferencePairs,
    pose_values,
    quaternion_to_yaw,
    to_stamp,
    topic_qos,
    twist_values,
    yaw_to_quaternion,
)
from selftrig_ros.nodes.parameters import ConfiguredNode, ParameterError, param
from selftrig_ros.nodes.readiness import GO, RUNNING, Readiness
from selftrig_ros.nodes.runtime import RunComplete, run_node, wait_for_all_acked
from selftrig_ros.nodes.visualisation import TrailPublisher
from selftrig_ros.topics import (
    CLOCK,
    CMD_VEL,
    MEASUREMENT,
    NEXT_TRANSMISSION,
    REFERENCE_MEASUREMENT,
    REFERENCE_POSE,
    REFERENCE_TWIST,
    ROBOT_ODOM,
    ROBOT_PATH,
    ROBOT_POSE,
    TRANSMISSION_LOST,
    TRUE_ERROR,
)

#: Wall period of the start-up check [s] (the handshake's own evaluation runs every 0.05 s).
STARTUP_PERIOD = 0.01


@dataclass(frozen=True)
class PlantParams:
    duration: float = param(12.0, "sim seconds to run; then the plant ends the run", low=0.0, high=1e6)
    real_time_factor: float = param(1.0, "sim seconds per wall second", low=1e-3, high=1e4, read_only=False)
    max_step: float = param(0.05, "largest wall interval credited to one tick [s] (load spikes)", low=1e-3, high=1.0)
    tick_period: float = param(0.002, "shortest wall interval between two simulation ticks [s]", low=1e-4, high=0.1)
    clock_rate: float = param(100.0, "/clock publication rate [Hz of sim time]; >= 20 so that the clock lags "
                              "a measurement by at most the receivers' max_future (0.05 s)", low=20.0, high=10000.0)
    pose_rate: float = param(50.0, "robot/pose publication rate [Hz of sim time]", low=0.1, high=10000.0)
    lockstep: bool = param(True, "hold sim time at each transmission until the controller answered", read_only=False)
    lockstep_timeout: float = param(2.0, "longest wall wait of one lockstep phase [s]", low=1e-3, high=600.0,
                                    read_only=False)
    reference_max_age: float = param(0.02, "lockstep waits for a reference sample newer than t_i minus this [s]; "
                                     "set to 1 / reference_generator rate; 0 disables the wait", low=0.0, high=10.0)
    fallback_interval: float = param(0.1, "transmit this long after the previous transmission when no schedule "
                                     "arrived [s] (a tau_max-safe interval)", low=1e-3, high=100.0, read_only=False)
    watchdog_timeout: float = param(0.5, "stop the robot when no command arrived this long after it was due "
                                    "[sim s]", low=0.0, high=100.0, read_only=False)
    drop_probability: float = param(0.0, "probability that a transmission is lost", low=0.0, high=0.99,
                                    read_only=False)
    seed: int = param(2, "seed of the sensor noise and link losses", low=0, high=2**31 - 1)
    nu_half_width: tuple = param((0.15, 0.15, 0.15), "half widths of the measurement noise nu [m, m, rad]")
    reference_noise_half_width: tuple = param((0.15, 0.15), "half widths of the w_hat_p noise [m/s, rad/s]")
    initial_pose: tuple = param((0.0, -0.5, 0.0), "R1's initial world pose (x [m], y [m], theta [rad])")
    participants: tuple = param(("reference_generator", "particle_filter", "trigger_controller"),
                                "nodes (names in the plant's namespace, or fully qualified) whose readiness the "
                                "start waits for; add 'recorder' or an observer when there is one")
    startup_timeout: float = param(60.0, "wall seconds to wait for the graph at t = 0", low=0.1, high=3600.0)
    odometry_every: int = param(5, "robot/odom (and robot/path) for viewers every this many robot/pose samples "
                                "(0: none)", low=0, high=1_000_000)
    max_age: float = param(5.0, "reject received stamps older than this [sim s] (0: no check)", low=0.0, high=1e6)
    max_future: float = param(0.05, "reject received stamps ahead of sim time by more than this [s]",
                              low=0.0, high=1e6)

    def __post_init__(self) -> None:
        if len(self.initial_pose) != 3:
            raise ParameterError(f"initial_pose needs (x, y, theta), got {self.initial_pose!r}")
        if len(self.nu_half_width) != 3 or len(self.reference_noise_half_width) != 2:
            raise ParameterError("nu_half_width needs 3 and reference_noise_half_width 2 values")


class PlantSim(ConfiguredNode):
    def __init__(self, **node_kwargs) -> None:
        # The plant owns sim time: its own clock is never /clock (use_sim_time true is refused).
        super().__init__("plant_sim", PlantParams, owns_sim_time=True, **node_kwargs)
        cfg = self.config
        self._sensor_rng = np.random.default_rng(cfg.seed)
        self._sensor = self._make_sensor(cfg)
        self.t_ns = 0
        self.pose = np.asarray(cfg.initial_pose, dtype=np.float64)
        self._pose_published_ns = -1
        self._clock_published_ns = -1
        self.u = np.zeros(2)
        self._u_stamp_ns = -1
        self._references = ReferencePairs()
        self._schedule_ns: int | None = None
        self._startup_schedule = False
        self.last_tx_ns: int | None = None
        self.next_tx_ns = 0
        self.transmissions: list[tuple[int, bool]] = []  # (t_i [ns], scheduled by the controller?)
        self._answer_cmd = False
        self._answer_schedule = False
        self._watchdog_ns: int | None = None
        self.watchdog_stopped = False
        self._phase = "startup"
        self._phase_deadline = time.monotonic() + cfg.startup_timeout
        self._wait_started = 0.0
        self._last_wall = time.monotonic()
        self.finished = False

        self._gate = MessageGate(self, self.diagnostics, max_future=cfg.max_future, max_age=cfg.max_age,
                                 now_ns=lambda: self.t_ns)
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK, topic_qos(CLOCK, GRID_STREAM_DEPTH))
        self._robot_pub = self.create_publisher(PoseStamped, ROBOT_POSE, topic_qos(ROBOT_POSE, GRID_STREAM_DEPTH))
        self._meas_pub = self.create_publisher(Vector3Stamped, MEASUREMENT, topic_qos(MEASUREMENT))
        self._ref_meas_pub = self.create_publisher(TwistStamped, REFERENCE_MEASUREMENT,
                                                   topic_qos(REFERENCE_MEASUREMENT))
        self._lost_pub = self.create_publisher(Header, TRANSMISSION_LOST, topic_qos(TRANSMISSION_LOST))
        self._truth_pub = self.create_publisher(Vector3Stamped, TRUE_ERROR, topic_qos(TRUE_ERROR))
        self._trail = TrailPublisher(self, ROBOT_ODOM, ROBOT_PATH, ROBOT_FRAME, cfg.odometry_every)
        self.create_subscription(TwistStamped, CMD_VEL, self._on_cmd, topic_qos(CMD_VEL))
        # Latched, but a queue of 10: with depth 1 a second sample arriving before the callback ran
        # (any other publisher on the topic) would replace the controller's schedule unseen.
        schedule_qos = topic_qos(NEXT_TRANSMISSION)
        schedule_qos.depth = 10
        self.create_subscription(Header, NEXT_TRANSMISSION, self._on_schedule, schedule_qos)
        self.create_subscription(PoseStamped, REFERENCE_POSE, self._on_reference_pose, topic_qos(REFERENCE_POSE))
        self.create_subscription(TwistStamped, REFERENCE_TWIST, self._on_reference_twist,
                                 topic_qos(REFERENCE_TWIST))
        self._clock_step_ns = round(NS_PER_S / cfg.clock_rate)
        self._pose_step_ns = round(NS_PER_S / cfg.pose_rate)
        self._timer = self.create_timer(cfg.tick_period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diagnostics.set_status("phase", self._phase)
        self._readiness = Readiness(self, diagnostics=self.diagnostics, coordinator=True)

    # ------------------------------------------------------------------ parameters

    def check_parameters(self, config: PlantParams) -> None:
        try:
            Sensor(noise=NoiseModel(nu_half_width=config.nu_half_width), rng=np.random.default_rng(0),
                   reference_noise_half_width=config.reference_noise_half_width,
                   drop_probability=config.drop_probability)
        except ValueError as exc:
            raise ParameterError(f"invalid sensor parameters: {exc}") from exc

    def _make_sensor(self, cfg: PlantParams) -> Sensor:
        return Sensor(noise=NoiseModel(nu_half_width=cfg.nu_half_width), rng=self._sensor_rng,
                      reference_noise_half_width=cfg.reference_noise_half_width,
                      drop_probability=cfg.drop_probability)

    def apply_parameters(self, config: PlantParams) -> None:
        # Same generator: a runtime change of drop_probability keeps the noise stream.
        self._sensor = self._make_sensor(config)

    # ------------------------------------------------------------------ subscriptions

    def _on_cmd(self, msg: TwistStamped) -> None:
        stamp = self._gate.accept(CMD_VEL, msg.header, twist_values(msg.twist), ROBOT_FRAME)
        if stamp is None:
            return
        if stamp < self._u_stamp_ns:
            self._gate.reject(CMD_VEL, "superseded", f"stamp {stamp} older than the applied command")
            return
        self.u = np.array([msg.twist.linear.x, msg.twist.angular.z])
        self._u_stamp_ns = stamp
        if self.last_tx_ns is not None and stamp >= self.last_tx_ns:
            self._watchdog_ns = None
            if stamp == self.last_tx_ns:
                self._answer_cmd = True
        if self.watchdog_stopped:
            self.watchdog_stopped = False
            self.get_logger().info(f"command resumed at t = {self.t_ns / NS_PER_S:.3f} s")
        self.diagnostics.set_status("applied_command", f"v={self.u[0]:.4f} w={self.u[1]:.4f}")
        self._end_wait()

    def _on_schedule(self, msg: Header) -> None:
        stamp = self._gate.accept(NEXT_TRANSMISSION, msg, (), None, allow_future=True)
        if stamp is None:
            return
        if self._phase == "startup" and stamp == 0:
            self._startup_schedule = True
            self._schedule_ns = 0
            return
        if self.last_tx_ns is None or stamp <= self.last_tx_ns:
            self._gate.reject(NEXT_TRANSMISSION, "not_after_last_transmission",
                              f"stamp {stamp / NS_PER_S:.6f} s")
            return
        self._schedule_ns = stamp
        self.next_tx_ns = max(stamp, self.t_ns)
        if stamp < self.t_ns:
            self.diagnostics.count("late_schedules")
        self._answer_schedule = True
        if self._phase == "running":
            self._arm_tick()  # the next event may now be earlier
        self._end_wait()

    def _on_reference_pose(self, msg: PoseStamped) -> None:
        stamp = self._gate.accept(REFERENCE_POSE, msg.header, pose_values(msg.pose), WORLD_FRAME)
        if stamp is not None:
            pose = (msg.pose.position.x, msg.pose.position.y, quaternion_to_yaw(msg.pose.orientation))
            if self._references.add(stamp, pose=np.array(pose)):
                self._end_wait()

    def _on_reference_twist(self, msg: TwistStamped) -> None:
        stamp = self._gate.accept(REFERENCE_TWIST, msg.header, twist_values(msg.twist), REFERENCE_FRAME)
        if stamp is not None:
            if self._references.add(stamp, twist=np.array([msg.twist.linear.x, msg.twist.angular.z])):
                self._end_wait()

    # ------------------------------------------------------------------ simulation

    def _tick(self) -> None:
        now = time.monotonic()
        if self._phase == "startup":
            self._last_wall = now
            self._startup()
        elif self._resolve_wait(now):
            elapsed = min(now - self._last_wall, self.config.max_step)
            self._last_wall = now
            target = self.t_ns + round(elapsed * self.config.real_time_factor * NS_PER_S)
            while self._phase == "running" and self.t_ns < target:
                self._advance_until(target)
        self._arm_tick()

    def _end_wait(self) -> None:
        """Run the tick at once when a callback may have completed a lockstep wait."""
        if self._phase in ("await_reference", "await_answer"):
            self._tick()

    def _arm_tick(self) -> None:
        """Set the tick timer to the wall time of the next event (a wait's deadline while waiting)."""
        cfg = self.config
        if self._phase == "running":
            wall = (self._next_event_ns() - self.t_ns) / (cfg.real_time_factor * NS_PER_S)
        elif self._phase == "startup":
            wall = STARTUP_PERIOD
        else:
            wall = self._phase_deadline - time.monotonic()
        self._timer.timer_period_ns = round(min(max(wall, cfg.tick_period), cfg.max_step) * NS_PER_S)
        self._timer.reset()

    def _startup(self) -> None:
        readiness = self._readiness
        missing = readiness.go_when_matched(self.config.participants)
        if readiness.state == GO:
            if self._references.latest is None:
                missing.append("the reference sample at t = 0")
            if not self._startup_schedule:
                missing.append("the controller's initial schedule (selftrig/next_transmission, stamp 0)")
            if not missing:
                self.get_logger().info("graph ready: starting sim time")
                readiness.set_state(RUNNING)
                self._set_phase("running")
                self._publish_clock()
                self._publish_robot_pose()
                self._transmission_due()
                return
        self.diagnostics.set_status("waiting_for", "; ".join(missing))
        if time.monotonic() > self._phase_deadline:
            raise ParameterError(f"start-up timed out after {self.config.startup_timeout:g} s waiting for "
                                 + "; ".join(missing))

    def _set_phase(self, phase: str) -> None:
        self._phase = phase
        self._wait_started = time.monotonic()
        self._phase_deadline = self._wait_started + self.config.lockstep_timeout
        self.diagnostics.set_status("phase", phase)

    def _resolve_wait(self, now: float) -> bool:
        """Leave a lockstep phase when its condition holds or it timed out; True when running.

        The wall time spent waiting is not credited to sim time (that is what lockstep means).
        """
        if self._phase == "await_reference":
            if self._reference_fresh() or self._timed_out(now, "reference"):
                self._transmit()
        if self._phase == "await_answer":
            if self._answer_cmd and self._answer_schedule:
                self.diagnostics.latency("lockstep_answer_wall", now - self._wait_started)
                self._set_phase("running")
                self._last_wall = now
            elif self._timed_out(now, "answer"):
                self._set_phase("running")
                self._last_wall = now
        return self._phase == "running"

    def _timed_out(self, now: float, what: str) -> bool:
        if now <= self._phase_deadline:
            return False
        self.diagnostics.count(f"lockstep_timeouts/{what}")
        self.diagnostics.throttled_warning(f"lockstep/{what}", f"lockstep wait for the {what} timed out at "
                                           f"t = {self.t_ns / NS_PER_S:.3f} s")
        return True

    def _reference_fresh(self) -> bool:
        if self._references.latest is None:
            return False
        age = self.t_ns - self._references.latest[0]
        return age < round(self.config.reference_max_age * NS_PER_S) or self.config.reference_max_age == 0.0

    def _next_grid(self, step_ns: int) -> int:
        return (self.t_ns // step_ns + 1) * step_ns

    def _next_event_ns(self) -> int:
        """Sim time of the next event: end, transmission, /clock or pose grid, watchdog deadline."""
        candidates = [round(self.config.duration * NS_PER_S), self.next_tx_ns, self._next_grid(self._clock_step_ns),
                      self._next_grid(self._pose_step_ns)]
        if self._watchdog_ns is not None:
            candidates.append(self._watchdog_ns)
        return min(candidates)

    def _advance_until(self, target: int) -> None:
        """Move to the next event at or before ``target`` and handle it."""
        end_ns = round(self.config.duration * NS_PER_S)
        event = max(min(target, self._next_event_ns()), self.t_ns)
        self._integrate_to(event)
        if self.t_ns >= end_ns:
            self._finish()
        if self.t_ns >= self.next_tx_ns:  # before the grid messages of the same instant (latency path)
            self._transmission_due()
        if self.t_ns % self._clock_step_ns == 0:
            self._publish_clock()
        if self.t_ns % self._pose_step_ns == 0:
            self._publish_robot_pose()
        if self._watchdog_ns is not None and self.t_ns >= self._watchdog_ns:
            self._watchdog_ns = None
            self.u = np.zeros(2)
            self.watchdog_stopped = True
            self.diagnostics.count("watchdog_stops")
            self.diagnostics.throttled_warning("watchdog", f"no command for {self.config.watchdog_timeout:g} s after "
                                               f"it was due: robot stopped at t = {self.t_ns / NS_PER_S:.3f} s")

    def _integrate_to(self, t_ns: int) -> None:
        if t_ns > self.t_ns:
            dt = (t_ns - self.t_ns) / NS_PER_S
            self.pose = advance_pose(self.pose[None, :], self.u[None, :], np.array([dt]))[0]
            self.t_ns = t_ns

    def _transmission_due(self) -> None:
        if self.config.lockstep and not self._reference_fresh():
            self._publish_clock()  # the generator's sim-time timer needs t_i to send the sample
            self._set_phase("await_reference")
            return
        self._transmit()

    def _reference_pose_now(self) -> tuple[np.ndarray, np.ndarray]:
        """R2's pose at the current sim time, extrapolated along the latest sample's arc, and its twist."""
        stamp, pose, twist = self._references.latest
        dt = (self.t_ns - stamp) / NS_PER_S
        return advance_pose(pose[None, :], twist[None, :], np.array([dt]))[0], twist

    def _transmit(self) -> None:
        t_i = self.t_ns
        scheduled = self._schedule_ns == t_i
        self.transmissions.append((t_i, scheduled))
        if not scheduled and t_i > 0:
            self.diagnostics.count("fallback_transmissions")
        self.last_tx_ns = t_i
        self.next_tx_ns = t_i + round(self.config.fallback_interval * NS_PER_S)
        self._answer_cmd = self._answer_schedule = False
        if self._references.latest is None:
            self.diagnostics.count("transmissions_without_reference")
            self._set_phase("running")
            return
        pose_r2, twist = self._reference_pose_now()
        stamp = to_stamp(t_i)
        transmission = self._sensor.sample(self.pose[None, :], pose_r2[None, :], twist)
        if transmission is None:
            self._lost_pub.publish(Header(stamp=stamp, frame_id=ROBOT_FRAME))
            self.diagnostics.count("transmissions_lost")
        else:
            self._publish_vector(self._meas_pub, MEASUREMENT, stamp, transmission.measurement)
            ref = TwistStamped()
            ref.header.stamp = stamp
            ref.header.frame_id = REFERENCE_FRAME
            ref.twist.linear.x, ref.twist.angular.z = (float(v) for v in transmission.reference_measurement)
            self._ref_meas_pub.publish(ref)
            self.diagnostics.published(REFERENCE_MEASUREMENT)
        truth = tracking_error(self.pose[None, :], pose_r2[None, :])[0]
        self._publish_vector(self._truth_pub, TRUE_ERROR, stamp, truth)
        self.diagnostics.count("transmissions")
        if self._watchdog_ns is None and not self.watchdog_stopped:
            self._watchdog_ns = t_i + round(self.config.watchdog_timeout * NS_PER_S)
        self._set_phase("await_answer" if self.config.lockstep else "running")

    def _publish_vector(self, publisher, topic: str, stamp, values) -> None:
        msg = Vector3Stamped()
        msg.header.stamp = stamp
        msg.header.frame_id = ROBOT_FRAME
        msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in values)
        publisher.publish(msg)
        self.diagnostics.published(topic)

    def _publish_clock(self) -> None:
        if self.t_ns == self._clock_published_ns:
            return
        self._clock_published_ns = self.t_ns
        self._clock_pub.publish(ClockMsg(clock=to_stamp(self.t_ns)))
        self.diagnostics.published(CLOCK)

    def _publish_robot_pose(self) -> None:
        # Once per instant: the end of the run (and an event at a grid instant) would otherwise
        # repeat the last sample, and a repeated stamp breaks the cost integral of a bag.
        if self.t_ns == self._pose_published_ns:
            return
        self._pose_published_ns = self.t_ns
        msg = PoseStamped()
        msg.header.stamp = to_stamp(self.t_ns)
        msg.header.frame_id = WORLD_FRAME
        msg.pose.position.x, msg.pose.position.y = float(self.pose[0]), float(self.pose[1])
        (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
         msg.pose.orientation.w) = yaw_to_quaternion(float(self.pose[2]))
        self._robot_pub.publish(msg)
        self.diagnostics.published(ROBOT_POSE)
        self._trail.add(self.t_ns, self.pose, self.u, self.diagnostics)

    def _finish(self) -> None:
        self._publish_clock()
        self._publish_robot_pose()
        self.diagnostics.publish()
        self.finished = True
        self._timer.cancel()
        # Bounded (as the two 2 s waits it replaces) and ended by SIGINT/SIGTERM at once.
        wait_for_all_acked((self._clock_pub, self._robot_pub), timeout=4.0)
        self.get_logger().info(f"duration {self.config.duration:g} s reached after "
                               f"{len(self.transmissions)} transmissions")
        raise RunComplete()


def main(args=None) -> int:
    return run_node(PlantSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
