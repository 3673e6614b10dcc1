"""particle_filter: the core ParticleFilter fed by the intermittent transmissions.

Inputs: selftrig/measurement (y_hat); selftrig/reference_measurement (w_hat_p, same stamp);
selftrig/transmission_lost (Header, stamp t_i: the plant reports a transmission the link dropped);
cmd_vel (the input held since the previous transmission).

At transmission t_i the filter predicts over tau = t_i - t_{i-1} with the inputs of that
interval, the command that answered t_{i-1} and the w_hat_p of t_{i-1} (what the controller
assumed; after a lost transmission the last w_hat_p before it, as in the controller), then
updates with y_hat (predict-only for a lost transmission); the first transmission initialises
the cloud. The update runs as soon as y_hat arrives: w_hat_p of t_i is only needed for the
*next* interval, so the estimate does not wait for it. The prediction is prepared as soon as the
controller's schedule (selftrig/next_transmission) and the inputs of the coming interval are in,
so a transmission that comes as scheduled costs only the update on the measurement -> estimate
path (/diagnostics ``status/prepared_predictions`` counts used and discarded ones; the numbers
are the same either way). When an input of the interval has not arrived, the filter waits up to
``command_wait`` wall seconds, then uses the latest one it has (counted as ``missing_commands``
and ``missing_references``; with no w_hat_p at all it re-initialises from y_hat). Output after
every transmission: selftrig/estimate (PoseWithCovarianceStamped,
frame base_link, stamp t_i: position.x = x1, position.y = x2, orientation = yaw x3; covariance
rows/columns x, y, yaw = indices 0, 1, 5 of the 6x6 matrix, the rest 0) and, with
``publish_particles``, selftrig/particles (geometry_msgs/PoseArray, same convention, the first
``particles_max`` particles; weights are not carried).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped, TwistStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.timer import Timer
from std_msgs.msg import Header

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.estimation.particle_filter import FilterSettings, ParticleFilter
from selftrig_ros.nodes.gate import RECEIVER_MAX_FUTURE_HELP, RECEIVER_MAX_FUTURE_S, MessageGate
from selftrig_ros.nodes.messages import (
    NS_PER_S,
    REFERENCE_FRAME,
    ROBOT_FRAME,
    to_stamp,
    topic_qos,
    twist_values,
    yaw_to_quaternion,
)
from selftrig_ros.nodes.parameters import ConfiguredNode, ParameterError, param
from selftrig_ros.nodes.problem_params import explicit_parameters, node_problem
from selftrig_ros.nodes.readiness import Readiness
from selftrig_ros.nodes.runtime import run_node
from selftrig_ros.topics import (
    CMD_VEL,
    ESTIMATE,
    MEASUREMENT,
    NEXT_TRANSMISSION,
    PARTICLES,
    REFERENCE_MEASUREMENT,
    TRANSMISSION_LOST,
)

_COV_INDEX = (0, 1, 5)  # x1, x2, x3 -> x, y, yaw of the 6x6 (x, y, z, roll, pitch, yaw) matrix


@dataclass(frozen=True)
class FilterParams:
    problem: str = param("paper", "the control problem: preset name (paper, tradeoff) or problem YAML file")
    problem_set: str = param("", "overrides of the problem, KEY=VALUE separated by ';' "
                                 "(e.g. 'noise.nu_half_width=[0.1, 0.1, 0.1]')")
    n_particles: int = param(1000, "number of particles; a runtime change resamples the cloud to the new size "
                             "(before the next transmission's prediction)", low=2, high=1_000_000, read_only=False)
    resample_threshold: float = param(0.5, "resample when ESS < this * n_particles", low=1e-6, high=1.0)
    resampler: str = param("systematic", "resampling scheme", choices=("systematic", "stratified"))
    soft_edge: float = param(0.02, "width of the likelihood shoulders outside the nu box [m, rad]", low=1e-9, high=10.0)
    roughening: float = param(0.2, "Gordon's roughening constant K (0 disables)", low=0.0, high=10.0)
    reinit_log_likelihood: float = param(-18.0, "re-initialise below this best log-likelihood", low=-1e6, high=-1e-9)
    seed: int = param(3, "seed of the filter's generator", low=0, high=2**31 - 1)
    e_w_half_width: tuple = param((0.3, 0.3), "half widths of the e_w box of the model [m/s, rad/s] (problem: "
                                  "noise.e_w_half_width); when given it must agree with the problem")
    nu_half_width: tuple = param((0.15, 0.15, 0.15), "half widths of the measurement noise box [m, m, rad] (problem: "
                                 "noise.nu_half_width); when given it must agree with the problem")
    publish_particles: bool = param(False, "also publish selftrig/particles (inspection)", read_only=False)
    particles_max: int = param(200, "particles carried by selftrig/particles", low=1, high=1_000_000, read_only=False)
    command_wait: float = param(0.5, "wall seconds to wait for the command of the previous transmission",
                                low=0.0, high=60.0, read_only=False)
    max_age: float = param(5.0, "reject stamps older than this [sim s] (0: no check)", low=0.0, high=1e6)
    max_future: float = param(RECEIVER_MAX_FUTURE_S, RECEIVER_MAX_FUTURE_HELP, low=0.0, high=1e6)

    def problem_config(self, explicit=None) -> ProblemConfig:
        """The problem of ``problem`` / ``problem_set``; refuses explicit noise parameters that disagree
        with it (nodes.problem_params.node_problem)."""
        return node_problem(self, explicit)

    def settings(self) -> FilterSettings:
        return FilterSettings(n_particles=self.n_particles, resample_threshold=self.resample_threshold,
                              resampler=self.resampler, soft_edge=self.soft_edge, roughening=self.roughening,
                              reinit_log_likelihood=self.reinit_log_likelihood)


class ParticleFilterNode(ConfiguredNode):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("particle_filter", FilterParams, **node_kwargs)
        cfg = self.config
        self._filter = ParticleFilter(problem=cfg.problem_config(explicit_parameters(self)),
                                      settings=cfg.settings(),
                                      rng=np.random.default_rng(cfg.seed))
        self._gate = MessageGate(self, self.diagnostics, max_future=cfg.max_future, max_age=cfg.max_age,
                                 on_time_reset=self._reset)
        self._reset("start")
        self._estimate_pub = self.create_publisher(PoseWithCovarianceStamped, ESTIMATE,
                                                   topic_qos(ESTIMATE))
        self._particles_pub = self.create_publisher(PoseArray, PARTICLES, topic_qos(PARTICLES))
        self.create_subscription(Vector3Stamped, MEASUREMENT, self._on_measurement,
                                 topic_qos(MEASUREMENT))
        self.create_subscription(TwistStamped, REFERENCE_MEASUREMENT, self._on_reference,
                                 topic_qos(REFERENCE_MEASUREMENT))
        self.create_subscription(Header, TRANSMISSION_LOST, self._on_lost, topic_qos(TRANSMISSION_LOST))
        self.create_subscription(TwistStamped, CMD_VEL, self._on_cmd, topic_qos(CMD_VEL))
        self.create_subscription(Header, NEXT_TRANSMISSION, self._on_schedule, topic_qos(NEXT_TRANSMISSION))
        self._retry_timer: Timer | None = None
        self.readiness = Readiness(self, diagnostics=self.diagnostics)

    def check_parameters(self, config: FilterParams) -> None:
        try:
            config.problem_config(explicit_parameters(self))
            config.settings()
        except ValueError as exc:
            raise ParameterError(f"invalid filter parameters: {exc}") from exc

    def apply_parameters(self, config: FilterParams) -> None:
        if config.n_particles != self._filter.settings.n_particles:
            self._filter.resize(config.n_particles)
            self._prepared_for = -1  # the prepared prediction was of the old cloud
            self._prepare_next()
            self.get_logger().info(f"particle count changed to {config.n_particles}")

    def _reset(self, _topic: str) -> None:
        self._pending: dict[int, np.ndarray | None] = {}  # stamp -> y_hat, None for a lost transmission
        self._references: dict[int, np.ndarray] = {}  # w_hat_p of transmissions not yet processed
        self._last_stamp: int | None = None  # None until the filter is initialised
        self._w_hat_prev: np.ndarray | None = None  # w_hat_p of the interval after _last_stamp
        self._reference_due: int | None = None  # stamp of the w_hat_p that _w_hat_prev still waits for
        self._command = (-1, np.zeros(2))
        self._ready_since: float | None = None
        self._schedule_ns = -1
        self._prepared_for = -1

    # ------------------------------------------------------------------ subscriptions

    def _on_measurement(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        stamp = self._gate.accept(MEASUREMENT, msg.header, (v.x, v.y, v.z), ROBOT_FRAME)
        if stamp is not None and self._is_new(stamp, MEASUREMENT):
            self._pending[stamp] = np.array([v.x, v.y, v.z])
            self._process()

    def _on_reference(self, msg: TwistStamped) -> None:
        stamp = self._gate.accept(REFERENCE_MEASUREMENT, msg.header, twist_values(msg.twist),
                                  REFERENCE_FRAME)
        if stamp is None:
            return
        w_hat = np.array([msg.twist.linear.x, msg.twist.angular.z])
        if stamp == self._reference_due:
            self._w_hat_prev, self._reference_due = w_hat, None
            self._process()
            self._prepare_next()
        elif self._is_new(stamp, REFERENCE_MEASUREMENT):
            self._references[stamp] = w_hat

    def _on_lost(self, msg: Header) -> None:
        stamp = self._gate.accept(TRANSMISSION_LOST, msg, (), ROBOT_FRAME)
        if stamp is not None and self._is_new(stamp, TRANSMISSION_LOST):
            self._pending[stamp] = None
            self._process()

    def _on_cmd(self, msg: TwistStamped) -> None:
        stamp = self._gate.accept(CMD_VEL, msg.header, twist_values(msg.twist), ROBOT_FRAME)
        if stamp is not None and stamp >= self._command[0]:
            self._command = (stamp, np.array([msg.twist.linear.x, msg.twist.angular.z]))
            self._process()
            self._prepare_next()

    def _on_schedule(self, msg: Header) -> None:
        stamp = self._gate.accept(NEXT_TRANSMISSION, msg, (), None, allow_future=True)
        if stamp is not None:
            self._schedule_ns = stamp
            self._prepare_next()

    def _prepare_next(self) -> None:
        """Predict over the scheduled interval before its measurement arrives (off the latency path).

        Needs the schedule and the inputs of the interval after the last transmission; the core
        filter adopts the prediction only if the next transmission comes exactly as scheduled.
        """
        last = self._last_stamp
        if (last is None or self._pending or self._schedule_ns <= last or not self._inputs_ready()
                or self._prepared_for == self._schedule_ns):
            return
        self._prepared_for = self._schedule_ns
        self._filter.prepare_predict(self._command[1], self._w_hat_prev, (self._schedule_ns - last) / NS_PER_S)

    def _is_new(self, stamp: int, topic: str) -> bool:
        if self._last_stamp is not None and stamp <= self._last_stamp:
            self._gate.reject(topic, "already_processed", f"stamp {stamp / NS_PER_S:.6f} s")
            return False
        return True

    # ------------------------------------------------------------------ filtering

    def _inputs_ready(self) -> bool:
        """The command and w_hat_p of the interval after the last transmission have arrived."""
        last = self._last_stamp
        return last is not None and self._command[0] >= last and self._reference_due is None

    def _process(self) -> None:
        while self._pending:
            stamp = min(self._pending)
            if self._last_stamp is not None and not self._inputs_ready():
                now = time.monotonic()
                self._ready_since = self._ready_since or now
                remaining = self.config.command_wait - (now - self._ready_since)
                if remaining > 0:
                    self._retry_in(remaining)
                    return
                if self._command[0] < self._last_stamp:
                    self.diagnostics.count("missing_commands")
                if self._reference_due is not None:
                    self.diagnostics.count("missing_references")
                    self._reference_due = None
            self._ready_since = None
            self._filter_step(stamp, self._pending.pop(stamp))

    def _retry_in(self, seconds: float) -> None:
        """Run :meth:`_process` again when the command wait expires (a one-shot timer: a periodic
        one would wake the node 50 times a second and delay measurements that arrive meanwhile)."""
        if self._retry_timer is None:
            self._retry_timer = self.create_timer(seconds, self._retry, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _retry(self) -> None:
        if self._retry_timer is not None:
            self.destroy_timer(self._retry_timer)
        self._retry_timer = None
        self._process()

    def _filter_step(self, stamp: int, y_hat: np.ndarray | None) -> None:
        started = time.perf_counter()
        lost = y_hat is None
        if self._last_stamp is None or self._w_hat_prev is None:  # no interval input can be predicted with
            if lost:
                self.diagnostics.count("lost_before_initialisation")
                return
            estimate = self._filter.initialise(y_hat)
        else:
            tau = (stamp - self._last_stamp) / NS_PER_S
            estimate = self._filter.step(self._command[1], self._w_hat_prev, tau, y_hat)
        if lost:
            self.diagnostics.count("predict_only_steps")
        else:
            self._reference_due = stamp
            self._adopt_reference()
        for old in [s for s in self._references if s <= stamp]:
            del self._references[old]
        if estimate.reinitialised:
            self.diagnostics.count("reinitialisations")
        self._last_stamp = stamp
        self.diagnostics.latency("filter_step_wall", time.perf_counter() - started)
        self._publish(stamp, estimate)
        self.diagnostics.set_status("ess", f"{estimate.ess:.1f}")
        self.diagnostics.set_status("prepared_predictions", f"used {self._filter.prepared_used}, "
                                    f"discarded {self._filter.prepared_discarded}")

    def _adopt_reference(self) -> None:
        """Take w_hat_p of the last transmission if it came before its measurement."""
        w_hat = None if self._reference_due is None else self._references.get(self._reference_due)
        if w_hat is not None:
            self._w_hat_prev, self._reference_due = w_hat, None

    def _publish(self, stamp_ns: int, estimate) -> None:
        header = Header(stamp=to_stamp(stamp_ns), frame_id=ROBOT_FRAME)
        msg = PoseWithCovarianceStamped(header=header)
        mean = estimate.mean
        msg.pose.pose = _pose(mean)
        covariance = np.zeros((6, 6))
        covariance[np.ix_(_COV_INDEX, _COV_INDEX)] = estimate.covariance
        msg.pose.covariance = covariance.ravel().tolist()
        self._estimate_pub.publish(msg)
        self.diagnostics.published(ESTIMATE)
        if self.config.publish_particles:
            cloud = PoseArray(header=header, poses=[_pose(p) for p in self._filter.particles[: self.config.particles_max]])
            self._particles_pub.publish(cloud)
            self.diagnostics.published(PARTICLES)


def _pose(x: np.ndarray) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y = float(x[0]), float(x[1])
    (pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w) = yaw_to_quaternion(float(x[2]))
    return pose


def main(args=None) -> int:
    return run_node(ParticleFilterNode, args, hostable=True)


if __name__ == "__main__":
    raise SystemExit(main())
