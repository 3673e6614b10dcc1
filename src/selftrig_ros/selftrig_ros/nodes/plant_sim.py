"""plant_sim: owns sim time, integrates every robot R1 of the run exactly and hosts their sensors.

Robots
------
``robots`` names the robots the plant simulates, each a namespace relative to the plant's: the
default ``[""]`` is one robot in the plant's own namespace (topics ``robot/pose``,
``selftrig/measurement``, ...; ``-r __ns:=/robot1`` moves it), ``["robot1", "robot2"]`` is a
fleet whose robot k publishes and reads ``/robotk/robot/pose``, ``/robotk/selftrig/measurement``,
... and is served by its own reference generator, filter and controller in ``/robotk``. There is
one time base (one /clock) and one code path: the single robot is the fleet of one. Robot k
(counting from 0) draws its sensor noise from ``default_rng(seed)`` for k = 0 and from
``default_rng([seed, k])`` otherwise, so a robot's noise does not depend on the fleet's size.
Its counters and status keys in /diagnostics are prefixed with ``<name>/`` (none for ``""``).

Time
----
Sim time is an integer number of nanoseconds advanced by a steady (wall) timer: every tick adds
``real_time_factor`` times the elapsed wall time, capped at ``max_step``. The tick sleeps until
the wall time of the next event (no shorter than ``tick_period``, no longer than ``max_step``)
and a lockstep wait ends in the callback that completes it: the plant does not poll, because
every wake-up of a Python node costs a fraction of a millisecond of the two cores that the
filter and the controller need at a transmission. Between events R1 moves on an exact arc
(core.dynamics.model.advance_pose), so results do not depend on the tick. Events: the
/clock grid (``clock_rate``), the robot/pose grid (``pose_rate``), transmission instants, the
watchdog deadline and ``duration``. /clock keeps to its grid (each instant once) and is not
published at transmission instants: a measurement is on the latency path to cmd_vel, and a
receiver that handles a clock tick first makes it wait (about 0.6 ms per rclpy wake-up here).
A receiver therefore sees a measurement up to one clock period (1 / ``clock_rate``, at most
0.05 s: the range of ``clock_rate``) before its clock reaches the stamp, more when /clock samples
are lost; the receivers' ``max_future`` (1 s, nodes.gate) admits both. The one exception is the
lockstep wait for a fresh reference sample, which publishes /clock at t_i so that the generator's
sim-time timer fires.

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
latest reference sample along its arc (core.dynamics.model.advance_pose with the latest twist). It
publishes selftrig/measurement and selftrig/reference_measurement (same stamp t_i), or, when the
link drops the transmission (``drop_probability``), selftrig/transmission_lost (Header, stamp
t_i: the receiver's deadline expiry, reported deterministically). Ground truth x goes to
selftrig/true_error (Vector3Stamped, frame base_link, z = x3) in both cases.
With ``lockstep`` (default) sim time stops at t_i: first until a reference sample newer than
t_i - ``reference_max_age`` arrived (so R2 is extrapolated from the sample of the latest
generator tick), then until cmd_vel stamped t_i and a schedule stamped > t_i arrived; each wait
is bounded by ``lockstep_timeout`` wall seconds (expiry is counted). In a fleet the waits are
per robot and sim time stays at t_i until every robot with a transmission at t_i has its answer
(phase ``holding``), so a fleet run is as deterministic as a single one. With ``catch_up`` the
wall time of a hold (up to :data:`MAX_CATCH_UP`) is made up afterwards, at most ``max_step`` per
tick, so that sim time keeps pace with ``real_time_factor`` on average instead of falling behind
by every hold (a fleet holds once per transmission of any robot). It is off by default: it
shortens the wall time after a stall of a reader before the run ends, and a recorder frozen for
1.5 s then lost the transmission streams of writers that stopped before it caught up
(tests/test_faults_recorder.py, 1 run in 3 or 4). The command then applies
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
At ``duration`` the plant publishes a final /clock and, in lockstep, holds until every robot's
reference sample of that instant arrived (bounded by ``lockstep_timeout``), then publishes the
final robot/pose, waits (bounded) until they are acknowledged and ends with exit code 0; the
launcher then stops the other nodes.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from selftrig_ros.core.config import NoiseModel
from selftrig_ros.core.dynamics.model import advance_pose, tracking_error
from selftrig_ros.core.dynamics.sensor import Sensor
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
#: Longest lockstep hold [wall s] that the plant makes up afterwards to keep pace with real time.
MAX_CATCH_UP = 1.0
#: A robot's name: a relative ROS namespace (letters, digits, underscores; '/' between tokens).
ROBOT_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


@dataclass(frozen=True)
class PlantParams:
    duration: float = param(12.0, "sim seconds to run; then the plant ends the run", low=0.0, high=1e6)
    real_time_factor: float = param(1.0, "sim seconds per wall second", low=1e-3, high=1e4, read_only=False)
    max_step: float = param(0.05, "largest wall interval credited to one tick [s] (load spikes)", low=1e-3, high=1.0)
    tick_period: float = param(0.002, "shortest wall interval between two simulation ticks [s]", low=1e-4, high=0.1)
    clock_rate: float = param(100.0, "/clock publication rate [Hz of sim time]; >= 20 so that the clock lags "
                              "a measurement by one period, well inside the receivers' max_future (1 s)",
                              low=20.0, high=10000.0)
    pose_rate: float = param(50.0, "robot/pose publication rate [Hz of sim time]", low=0.1, high=10000.0)
    lockstep: bool = param(True, "hold sim time at each transmission until the controller answered", read_only=False)
    catch_up: bool = param(False, "lockstep: make up the wall time of each hold afterwards, so that sim time keeps "
                           "pace with real_time_factor on average (for fleets at real time)", read_only=False)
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
    robots: tuple = param(("",), "the robots to simulate, each a namespace relative to the plant's "
                          "('' = the plant's own namespace: one robot); e.g. ['robot1', 'robot2'] for a fleet")
    participants: tuple = param(("reference_generator", "particle_filter", "trigger_controller"),
                                "nodes (names in the plant's namespace, or fully qualified) whose readiness the "
                                "start waits for; add 'recorder' or an observer when there is one")
    startup_timeout: float = param(180.0, "wall seconds to wait for the graph at t = 0 (a fleet of 8 took over "
                                   "60 s to start on a 2-core machine)", low=0.1, high=3600.0)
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
        if self.robots != ("",):
            bad = [name for name in self.robots if not ROBOT_NAME.fullmatch(name)]
            if bad or len(set(self.robots)) != len(self.robots):
                raise ParameterError(f"robots must be distinct relative namespaces (e.g. 'robot1'), or [''] for one "
                                     f"robot in the plant's namespace; got {list(self.robots)!r}")


class SimulatedRobot:
    """One robot R1 of the plant: its pose and held input, its sensor, its topics and its lockstep wait.

    Parameters
    ----------
    plant : the PlantSim that owns sim time (``plant.t_ns``) and the node.
    name : the robot's namespace relative to the plant's ("" for the plant's own).
    index : position in ``robots`` (selects the noise stream).
    """

    def __init__(self, plant: PlantSim, name: str, index: int) -> None:
        cfg = plant.config
        self.plant, self.name = plant, name
        self._prefix = f"{name}/" if name else ""
        self._rng = np.random.default_rng(cfg.seed if index == 0 else [cfg.seed, index])
        self.sensor = self.make_sensor(cfg)
        self.pose = np.asarray(cfg.initial_pose, dtype=np.float64)
        self.u = np.zeros(2)
        self._u_stamp_ns = -1
        self._pose_published_ns = -1
        self.references = ReferencePairs()
        self.schedule_ns: int | None = None
        self.startup_schedule = False
        self.last_tx_ns: int | None = None
        self.next_tx_ns = 0
        self.transmissions: list[tuple[int, bool]] = []  # (t_i [ns], scheduled by the controller?)
        self._answer_cmd = False
        self._answer_schedule = False
        self.watchdog_ns: int | None = None
        self.watchdog_stopped = False
        #: The lockstep wait at the current instant: None, "reference", "answer" or, at the end of
        #: the run, "final_reference".
        self.wait: str | None = None
        self.wait_started = 0.0
        self.wait_deadline = 0.0

        node = plant
        self._robot_pub = node.create_publisher(PoseStamped, self.topic(ROBOT_POSE),
                                                topic_qos(ROBOT_POSE, GRID_STREAM_DEPTH))
        self._meas_pub = node.create_publisher(Vector3Stamped, self.topic(MEASUREMENT), topic_qos(MEASUREMENT))
        self._ref_meas_pub = node.create_publisher(TwistStamped, self.topic(REFERENCE_MEASUREMENT),
                                                   topic_qos(REFERENCE_MEASUREMENT))
        self._lost_pub = node.create_publisher(Header, self.topic(TRANSMISSION_LOST), topic_qos(TRANSMISSION_LOST))
        self._truth_pub = node.create_publisher(Vector3Stamped, self.topic(TRUE_ERROR), topic_qos(TRUE_ERROR))
        self._trail = TrailPublisher(node, self.topic(ROBOT_ODOM), self.topic(ROBOT_PATH), ROBOT_FRAME,
                                     cfg.odometry_every)
        node.create_subscription(TwistStamped, self.topic(CMD_VEL), self._on_cmd, topic_qos(CMD_VEL))
        # Latched, but a queue of 10: with depth 1 a second sample arriving before the callback ran
        # (any other publisher on the topic) would replace the controller's schedule unseen.
        schedule_qos = topic_qos(NEXT_TRANSMISSION)
        schedule_qos.depth = 10
        node.create_subscription(Header, self.topic(NEXT_TRANSMISSION), self._on_schedule, schedule_qos)
        node.create_subscription(PoseStamped, self.topic(REFERENCE_POSE), self._on_reference_pose,
                                 topic_qos(REFERENCE_POSE))
        node.create_subscription(TwistStamped, self.topic(REFERENCE_TWIST), self._on_reference_twist,
                                 topic_qos(REFERENCE_TWIST))

    def topic(self, name: str) -> str:
        """The robot's topic ``name`` (a contract name of topics.py), relative to the plant's namespace."""
        return self._prefix + name

    def key(self, name: str) -> str:
        """The robot's /diagnostics key ``name``."""
        return self._prefix + name

    def make_sensor(self, cfg: PlantParams) -> Sensor:
        # The robot's own generator: a runtime change of drop_probability keeps the noise stream.
        return Sensor(noise=NoiseModel(nu_half_width=cfg.nu_half_width), rng=self._rng,
                      reference_noise_half_width=cfg.reference_noise_half_width,
                      drop_probability=cfg.drop_probability)

    # ------------------------------------------------------------------ subscriptions

    def _on_cmd(self, msg: TwistStamped) -> None:
        plant, topic = self.plant, self.topic(CMD_VEL)
        stamp = plant.gate.accept(topic, msg.header, twist_values(msg.twist), ROBOT_FRAME)
        if stamp is None:
            return
        if stamp < self._u_stamp_ns:
            plant.gate.reject(topic, "superseded", f"stamp {stamp} older than the applied command")
            return
        self.u = np.array([msg.twist.linear.x, msg.twist.angular.z])
        self._u_stamp_ns = stamp
        if self.last_tx_ns is not None and stamp >= self.last_tx_ns:
            self.watchdog_ns = None
            if stamp == self.last_tx_ns:
                self._answer_cmd = True
        if self.watchdog_stopped:
            self.watchdog_stopped = False
            plant.get_logger().info(f"{self._prefix}command resumed at t = {plant.t_ns / NS_PER_S:.3f} s")
        plant.diagnostics.set_status(self.key("applied_command"), f"v={self.u[0]:.4f} w={self.u[1]:.4f}")
        plant.end_wait()

    def _on_schedule(self, msg: Header) -> None:
        plant, topic = self.plant, self.topic(NEXT_TRANSMISSION)
        stamp = plant.gate.accept(topic, msg, (), None, allow_future=True)
        if stamp is None:
            return
        if plant.phase == "startup" and stamp == 0:
            self.startup_schedule = True
            self.schedule_ns = 0
            return
        if self.last_tx_ns is None or stamp <= self.last_tx_ns:
            plant.gate.reject(topic, "not_after_last_transmission", f"stamp {stamp / NS_PER_S:.6f} s")
            return
        self.schedule_ns = stamp
        self.next_tx_ns = max(stamp, plant.t_ns)
        if stamp < plant.t_ns:
            plant.diagnostics.count(self.key("late_schedules"))
        self._answer_schedule = True
        plant.schedule_changed()
        plant.end_wait()

    def _on_reference_pose(self, msg: PoseStamped) -> None:
        stamp = self.plant.gate.accept(self.topic(REFERENCE_POSE), msg.header, pose_values(msg.pose), WORLD_FRAME)
        if stamp is not None:
            pose = (msg.pose.position.x, msg.pose.position.y, quaternion_to_yaw(msg.pose.orientation))
            if self.references.add(stamp, pose=np.array(pose)):
                self.plant.end_wait()

    def _on_reference_twist(self, msg: TwistStamped) -> None:
        stamp = self.plant.gate.accept(self.topic(REFERENCE_TWIST), msg.header, twist_values(msg.twist),
                                       REFERENCE_FRAME)
        if stamp is not None and self.references.add(stamp, twist=np.array([msg.twist.linear.x,
                                                                             msg.twist.angular.z])):
            self.plant.end_wait()

    # ------------------------------------------------------------------ simulation

    def integrate(self, dt: float) -> None:
        """Move ``dt`` seconds on the exact arc of the held input."""
        self.pose = advance_pose(self.pose[None, :], self.u[None, :], np.array([dt]))[0]

    def reference_fresh(self) -> bool:
        if self.references.latest is None:
            return False
        max_age = self.plant.config.reference_max_age
        return max_age == 0.0 or self.plant.t_ns - self.references.latest[0] < round(max_age * NS_PER_S)

    def start_wait(self, what: str | None) -> None:
        self.wait = what
        self.wait_started = time.monotonic()
        self.wait_deadline = self.wait_started + self.plant.config.lockstep_timeout

    def resolve_wait(self, now: float) -> None:
        """Leave the lockstep wait when its condition holds or it timed out."""
        if self.wait in ("reference", "final_reference") and (self.reference_fresh()
                                                               or self._timed_out(now, "reference")):
            if self.wait == "reference":
                self.transmit()
            else:
                self.wait = None
        if self.wait == "answer":
            if self._answer_cmd and self._answer_schedule:
                self.plant.diagnostics.latency(self.key("lockstep_answer_wall"), now - self.wait_started)
                self.wait = None
            elif self._timed_out(now, "answer"):
                self.wait = None

    def _timed_out(self, now: float, what: str) -> bool:
        if now <= self.wait_deadline:
            return False
        plant = self.plant
        plant.diagnostics.count(self.key(f"lockstep_timeouts/{what}"))
        plant.diagnostics.throttled_warning(self.key(f"lockstep/{what}"), f"{self._prefix}lockstep wait for the "
                                            f"{what} timed out at t = {plant.t_ns / NS_PER_S:.3f} s")
        return True

    def transmission_due(self) -> None:
        if self.plant.config.lockstep and not self.reference_fresh():
            self.plant.publish_clock()  # the generator's sim-time timer needs t_i to send the sample
            self.start_wait("reference")
            return
        self.transmit()

    def _reference_pose_now(self) -> tuple[np.ndarray, np.ndarray]:
        """R2's pose at the current sim time, extrapolated along the latest sample's arc, and its twist."""
        assert self.references.latest is not None, "a transmission waits for the first reference sample"
        stamp, pose, twist = self.references.latest
        dt = (self.plant.t_ns - stamp) / NS_PER_S
        return advance_pose(pose[None, :], twist[None, :], np.array([dt]))[0], twist

    def transmit(self) -> None:
        plant, cfg = self.plant, self.plant.config
        t_i = plant.t_ns
        scheduled = self.schedule_ns == t_i
        self.transmissions.append((t_i, scheduled))
        if not scheduled and t_i > 0:
            plant.diagnostics.count(self.key("fallback_transmissions"))
        self.last_tx_ns = t_i
        self.next_tx_ns = t_i + round(cfg.fallback_interval * NS_PER_S)
        self._answer_cmd = self._answer_schedule = False
        if self.references.latest is None:
            plant.diagnostics.count(self.key("transmissions_without_reference"))
            self.wait = None
            return
        pose_r2, twist = self._reference_pose_now()
        stamp = to_stamp(t_i)
        transmission = self.sensor.sample(self.pose[None, :], pose_r2[None, :], twist)
        if transmission is None:
            self._lost_pub.publish(Header(stamp=stamp, frame_id=ROBOT_FRAME))
            plant.diagnostics.count(self.key("transmissions_lost"))
        else:
            self._publish_vector(self._meas_pub, MEASUREMENT, stamp, transmission.measurement)
            ref = TwistStamped()
            ref.header.stamp = stamp
            ref.header.frame_id = REFERENCE_FRAME
            ref.twist.linear.x, ref.twist.angular.z = (float(v) for v in transmission.reference_measurement)
            self._ref_meas_pub.publish(ref)
            plant.diagnostics.published(self.topic(REFERENCE_MEASUREMENT))
        truth = tracking_error(self.pose[None, :], pose_r2[None, :])[0]
        self._publish_vector(self._truth_pub, TRUE_ERROR, stamp, truth)
        plant.diagnostics.count(self.key("transmissions"))
        if self.watchdog_ns is None and not self.watchdog_stopped:
            self.watchdog_ns = t_i + round(cfg.watchdog_timeout * NS_PER_S)
        self.start_wait("answer" if cfg.lockstep else None)

    def check_watchdog(self) -> None:
        plant = self.plant
        if self.watchdog_ns is not None and plant.t_ns >= self.watchdog_ns:
            self.watchdog_ns = None
            self.u = np.zeros(2)
            self.watchdog_stopped = True
            plant.diagnostics.count(self.key("watchdog_stops"))
            plant.diagnostics.throttled_warning(
                self.key("watchdog"), f"{self._prefix}no command for {plant.config.watchdog_timeout:g} s after it "
                f"was due: robot stopped at t = {plant.t_ns / NS_PER_S:.3f} s")

    def _publish_vector(self, publisher, topic: str, stamp, values) -> None:
        msg = Vector3Stamped()
        msg.header.stamp = stamp
        msg.header.frame_id = ROBOT_FRAME
        msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in values)
        publisher.publish(msg)
        self.plant.diagnostics.published(self.topic(topic))

    def publish_pose(self) -> None:
        # Once per instant: the end of the run (and an event at a grid instant) would otherwise
        # repeat the last sample, and a repeated stamp breaks the cost integral of a bag.
        t_ns = self.plant.t_ns
        if t_ns == self._pose_published_ns:
            return
        self._pose_published_ns = t_ns
        msg = PoseStamped()
        msg.header.stamp = to_stamp(t_ns)
        msg.header.frame_id = WORLD_FRAME
        msg.pose.position.x, msg.pose.position.y = float(self.pose[0]), float(self.pose[1])
        (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
         msg.pose.orientation.w) = yaw_to_quaternion(float(self.pose[2]))
        self._robot_pub.publish(msg)
        self.plant.diagnostics.published(self.topic(ROBOT_POSE))
        self._trail.add(t_ns, self.pose, self.u, self.plant.diagnostics)


class PlantSim(ConfiguredNode):
    def __init__(self, **node_kwargs) -> None:
        # The plant owns sim time: its own clock is never /clock (use_sim_time true is refused).
        super().__init__("plant_sim", PlantParams, owns_sim_time=True, **node_kwargs)
        cfg = self.config
        self.t_ns = 0
        self._clock_published_ns = -1
        self.phase = "startup"
        self._end_held = False
        self._startup_deadline = time.monotonic() + cfg.startup_timeout
        self._last_wall = time.monotonic()
        self._owed_wall = 0.0  # wall seconds of lockstep holds not yet made up (see _resolve_waits)
        self.finished = False

        self.gate = MessageGate(self, self.diagnostics, max_future=cfg.max_future, max_age=cfg.max_age,
                                now_ns=lambda: self.t_ns)
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK, topic_qos(CLOCK, GRID_STREAM_DEPTH))
        self.robots = tuple(SimulatedRobot(self, name, index) for index, name in enumerate(cfg.robots))
        self._clock_step_ns = round(NS_PER_S / cfg.clock_rate)
        self._pose_step_ns = round(NS_PER_S / cfg.pose_rate)
        self._timer = self.create_timer(cfg.tick_period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diagnostics.set_status("phase", self.phase)
        self.readiness = Readiness(self, diagnostics=self.diagnostics, coordinator=True)

    # ------------------------------------------------------------------ parameters

    def check_parameters(self, config: PlantParams) -> None:
        try:
            Sensor(noise=NoiseModel(nu_half_width=config.nu_half_width), rng=np.random.default_rng(0),
                   reference_noise_half_width=config.reference_noise_half_width,
                   drop_probability=config.drop_probability)
        except ValueError as exc:
            raise ParameterError(f"invalid sensor parameters: {exc}") from exc

    def apply_parameters(self, config: PlantParams) -> None:
        for robot in self.robots:
            robot.sensor = robot.make_sensor(config)

    # ------------------------------------------------------------------ called by the robots

    def end_wait(self) -> None:
        """Run the tick at once when a callback may have completed a lockstep wait."""
        if self.phase == "holding":
            self._tick()

    def schedule_changed(self) -> None:
        if self.phase == "running":
            self._arm_tick()  # the next event may now be earlier

    def publish_clock(self) -> None:
        if self.t_ns == self._clock_published_ns:
            return
        self._clock_published_ns = self.t_ns
        self._clock_pub.publish(ClockMsg(clock=to_stamp(self.t_ns)))
        self.diagnostics.published(CLOCK)

    # ------------------------------------------------------------------ simulation

    def _tick(self) -> None:
        now = time.monotonic()
        if self.phase == "startup":
            self._last_wall = now
            self._startup()
        elif self._resolve_waits(now):
            credit = now - self._last_wall + self._owed_wall
            elapsed = min(credit, self.config.max_step)
            self._owed_wall = credit - elapsed if self._catching_up() else 0.0
            self._last_wall = now
            target = self.t_ns + round(elapsed * self.config.real_time_factor * NS_PER_S)
            while self.phase == "running" and self.t_ns < target:
                self._advance_until(target)
            if self._catching_up() and self.phase == "holding":  # the credit not used is still owed
                self._owed_wall += (target - self.t_ns) / (self.config.real_time_factor * NS_PER_S)
        self._arm_tick()

    def _arm_tick(self) -> None:
        """Set the tick timer to the wall time of the next event (the first wait deadline while holding)."""
        cfg = self.config
        if self.phase == "running":
            wall = (self._next_event_ns() - self.t_ns) / (cfg.real_time_factor * NS_PER_S) - self._owed_wall
        elif self.phase == "startup":
            wall = STARTUP_PERIOD
        else:
            wall = min(r.wait_deadline for r in self.robots if r.wait) - time.monotonic()
        self._timer.timer_period_ns = round(min(max(wall, cfg.tick_period), cfg.max_step) * NS_PER_S)
        self._timer.reset()

    def _startup(self) -> None:
        readiness = self.readiness
        missing = readiness.go_when_matched(self.config.participants)
        if readiness.state == GO:
            for robot in self.robots:
                if robot.references.latest is None:
                    missing.append(f"the reference sample at t = 0 ({robot.topic(REFERENCE_POSE)})")
                if not robot.startup_schedule:
                    missing.append(f"the controller's initial schedule ({robot.topic(NEXT_TRANSMISSION)}, stamp 0)")
            if not missing:
                self.get_logger().info("graph ready: starting sim time")
                readiness.set_state(RUNNING)
                self._set_phase("running")
                self.publish_clock()
                for robot in self.robots:
                    robot.publish_pose()
                    robot.transmission_due()
                self._hold_if_waiting()
                return
        self.diagnostics.set_status("waiting_for", "; ".join(missing))
        if time.monotonic() > self._startup_deadline:
            raise ParameterError(f"start-up timed out after {self.config.startup_timeout:g} s waiting for "
                                 + "; ".join(missing))

    def _set_phase(self, phase: str) -> None:
        if phase != self.phase:
            self.phase = phase
            self.diagnostics.set_status("phase", phase)

    def _hold_if_waiting(self) -> None:
        if any(robot.wait for robot in self.robots):
            self._set_phase("holding")

    def _resolve_waits(self, now: float) -> bool:
        """Resolve every robot's lockstep wait; True (running) once none waits.

        The wall time spent holding is not credited to sim time (that is what lockstep means).
        """
        if self.phase != "holding":
            return True
        for robot in self.robots:
            robot.resolve_wait(now)
        if any(robot.wait for robot in self.robots):
            return False
        self._set_phase("running")
        # catch_up: the hold is owed to the real-time schedule and repaid (at most max_step per
        # tick) while running, so that sim time keeps pace with the wall clock on average; a fleet
        # holds once per transmission of any robot, and without repaying it the fleet fell behind
        # real time by the sum of its holds. Bounded: a longer stall (a frozen node) is not made up.
        if self._catching_up():
            self._owed_wall = min(self._owed_wall + now - self._last_wall, MAX_CATCH_UP)
        self._last_wall = now
        return True

    def _catching_up(self) -> bool:
        return self.config.lockstep and self.config.catch_up

    def _next_grid(self, step_ns: int) -> int:
        return (self.t_ns // step_ns + 1) * step_ns

    def _next_event_ns(self) -> int:
        """Sim time of the next event: end, a transmission, /clock or pose grid, a watchdog deadline."""
        candidates = [round(self.config.duration * NS_PER_S), self._next_grid(self._clock_step_ns),
                      self._next_grid(self._pose_step_ns)]
        for robot in self.robots:
            candidates.append(robot.next_tx_ns)
            if robot.watchdog_ns is not None:
                candidates.append(robot.watchdog_ns)
        return min(candidates)

    def _advance_until(self, target: int) -> None:
        """Move to the next event at or before ``target`` and handle it."""
        end_ns = round(self.config.duration * NS_PER_S)
        event = max(min(target, self._next_event_ns()), self.t_ns)
        if event > self.t_ns:
            dt = (event - self.t_ns) / NS_PER_S
            for robot in self.robots:
                robot.integrate(dt)
            self.t_ns = event
        if self.t_ns >= end_ns:
            if self._hold_for_final_references():
                return
            self._finish()
        for robot in self.robots:  # before the grid messages of the same instant (latency path)
            if self.t_ns >= robot.next_tx_ns:
                robot.transmission_due()
        if self.t_ns % self._clock_step_ns == 0:
            self.publish_clock()
        if self.t_ns % self._pose_step_ns == 0:
            for robot in self.robots:
                robot.publish_pose()
        for robot in self.robots:
            robot.check_watchdog()
        self._hold_if_waiting()

    def _hold_for_final_references(self) -> bool:
        """Lockstep, once at ``duration``: hold until every robot's reference sample of that
        instant arrived (the generator's sim-time timer needs the final /clock first); without the
        hold the plant could end the run before the generator sent it, and the bag would miss the
        grid's last reference sample. True while holding."""
        if not self.config.lockstep or self._end_held:
            return False
        self._end_held = True
        self.publish_clock()
        for robot in self.robots:
            if not robot.reference_fresh():
                robot.start_wait("final_reference")
        self._hold_if_waiting()
        return self.phase == "holding"

    def _finish(self) -> None:
        self.publish_clock()
        for robot in self.robots:
            robot.publish_pose()
        self.diagnostics.publish()
        self.finished = True
        self._timer.cancel()
        # Every writer of the plant, not only the grid streams: a recorder that is behind (a
        # stall) takes the transmission streams last, and a writer gone before it acknowledged
        # them takes them along (tests/test_faults_recorder.py once lost 56 of 67 measurements so).
        # Bounded, and ended by SIGINT/SIGTERM at once.
        wait_for_all_acked(list(self.publishers), timeout=4.0)
        count = sum(len(robot.transmissions) for robot in self.robots)
        self.get_logger().info(f"duration {self.config.duration:g} s reached after {count} transmissions"
                               + (f" of {len(self.robots)} robots" if len(self.robots) > 1 else ""))
        raise RunComplete()


def main(args=None) -> int:
    return run_node(PlantSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
