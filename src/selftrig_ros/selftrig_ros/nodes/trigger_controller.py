"""trigger_controller: at each transmission, the held input and the time of the next transmission.

Start-up: the problem comes from the ``problem`` and ``problem_set`` parameters; explicit
k1, k2, k3, tau_min, e_w_half_width, nu_half_width, tau_max, tau_max_value must agree with it
(nodes.problem_params). Then the node builds the tau_max provider the problem names and the
policy from ONE factory call (:func:`build_policy`). ``policy:=adp`` with a missing or unreadable model file fails fast
(exit 1) unless ``fallback:=tau_max``; then the node runs the tau_max policy and /diagnostics
says so at level WARN (``status/policy``, ``status/fallback_reason``). When the plant says
``go`` in the readiness handshake (nodes.readiness: every endpoint of the run has matched), it
publishes the initial latched schedule (stamp 0), which the plant waits for before sim time starts.

Per transmission t_i: the estimate (stamp t_i) is paired with the reference measurement of the
same stamp (or with the last one when selftrig/transmission_lost reports t_i lost); the node
publishes cmd_vel (TwistStamped, frame base_link, stamp t_i, linear.x = v, angular.z = w: the
control law, which does not depend on the interval) at once; then the policy decides and the
node publishes selftrig/tau (Vector3Stamped, stamp t_i, x = tau, y = tau_max,
z = tau_min) and selftrig/next_transmission (Header, stamp t_i + tau, latched). With
``transmit_at_reference_changes`` the interval is cut at the next of ``reference_changes``
(core.policies.until_reference_change, in integer nanoseconds): the planner's switches of the
reference, which the policy's model does not know of.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, TwistStamped, Vector3Stamped
from std_msgs.msg import Header

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ModelFileError
from selftrig_ros.core.dynamics.reference import ReferenceSchedule
from selftrig_ros.core.policies import Policy, held_input, make_policy, until_reference_change
from selftrig_ros.nodes.gate import RECEIVER_MAX_FUTURE_HELP, RECEIVER_MAX_FUTURE_S, MessageGate
from selftrig_ros.nodes.messages import (
    NS_PER_S,
    REFERENCE_FRAME,
    ROBOT_FRAME,
    pose_values,
    quaternion_to_yaw,
    to_stamp,
    topic_qos,
    twist_values,
)
from selftrig_ros.nodes.parameters import ConfiguredNode, ParameterError, param
from selftrig_ros.nodes.problem_params import explicit_parameters, node_problem
from selftrig_ros.nodes.readiness import Readiness
from selftrig_ros.nodes.runtime import run_node
from selftrig_ros.topics import CMD_VEL, ESTIMATE, NEXT_TRANSMISSION, REFERENCE_MEASUREMENT, TAU, TRANSMISSION_LOST

_CHECKED = "; when given it must agree with the problem (else the node refuses to start)"


#: Schedules kept by the latched selftrig/next_transmission writer (at 0.1 s intervals, 10 s).
SCHEDULE_HISTORY = 100

#: The case study's reference changes (reference_generator's default schedule_starts after 0).
CASE_STUDY_CHANGES = ReferenceSchedule.case_study().starts[1:]


@dataclass(frozen=True)
class ControllerParams:
    problem: str = param("paper", "the control problem: preset name (paper, tradeoff) or problem YAML file")
    problem_set: str = param("", "overrides of the problem, KEY=VALUE separated by ';' "
                                 "(e.g. 'tau_max=constant:0.25; cost.sampling_cost=5')")
    policy: str = param("adp", "triggering policy; changeable at runtime, effective at the next transmission",
                        choices=("adp", "tau_max", "periodic", "event"), read_only=False)
    sampling_cost: float = param(-1.0, "sampling cost S per transmission the adp policy trades against tracking "
                                 "(< 0: the problem's cost.sampling_cost, which the node then shows here); "
                                 "changeable at runtime, effective at the next transmission: within the "
                                 "trained range of a network conditioned on S, else equal to its card's S",
                                 low=-1.0, high=1e9, read_only=False)
    model_path: str = param("", "value network checkpoint for adp ('' = the network in the models directory whose card matches the problem)")
    fallback: str = param("none", "what to run when the adp model cannot be loaded", choices=("none", "tau_max"))
    tau_max: str = param("lmi", "tau_max provider (problem field tau_max)" + _CHECKED,
                         choices=("lmi", "mati", "constant"))
    tau_max_value: float = param(0.3, "tau_max of the 'constant' provider [s] (problem: tau_max=constant:VALUE)"
                                 + _CHECKED, low=1e-6, high=100.0)
    period: float = param(0.3, "interval of the periodic policy [s]", low=1e-6, high=100.0, read_only=False)
    event_sigma: float = param(0.5, "relative threshold of the event policy", low=0.0, high=100.0, read_only=False)
    event_epsilon: float = param(0.05, "absolute floor of the event threshold", low=0.0, high=100.0, read_only=False)
    k1: float = param(1.5, "gain k1 of the tracking law (problem: gains.k1)" + _CHECKED, low=1e-9, high=1e3)
    k2: float = param(1.2, "gain k2 of the tracking law (problem: gains.k2)" + _CHECKED, low=1e-9, high=1e3)
    k3: float = param(1.1, "gain k3 of the tracking law (problem: gains.k3)" + _CHECKED, low=1e-9, high=1e3)
    tau_min: float = param(0.01, "smallest allowed interval [s] (problem: tau_min)" + _CHECKED, low=1e-6, high=100.0)
    e_w_half_width: tuple = param((0.3, 0.3), "half widths of the e_w box [m/s, rad/s] (problem: "
                                  "noise.e_w_half_width)" + _CHECKED)
    nu_half_width: tuple = param((0.15, 0.15, 0.15), "half widths of the measurement noise box [m, m, rad] "
                                 "(problem: noise.nu_half_width)" + _CHECKED)
    transmit_at_reference_changes: bool = param(
        False, "also transmit at each of reference_changes, where the planner switches the reference (not the "
               "paper's scheme); changeable at runtime, effective at the next transmission", read_only=False)
    reference_changes: tuple = param(
        CASE_STUDY_CHANGES, "sim times [s] at which the reference changes (reference_generator's schedule_starts "
                            "after the first), used with transmit_at_reference_changes", read_only=False)
    max_age: float = param(5.0, "reject stamps older than this [sim s] (0: no check)", low=0.0, high=1e6)
    max_future: float = param(RECEIVER_MAX_FUTURE_S, RECEIVER_MAX_FUTURE_HELP, low=0.0, high=1e6)

    def __post_init__(self) -> None:
        changes = self.reference_changes
        if not all(math.isfinite(t) and t > 0 for t in changes) or any(b <= a for a, b in zip(changes, changes[1:])):
            raise ParameterError(f"reference_changes must be finite sim times > 0 in increasing order, got {list(changes)}")

    @property
    def reference_change_stamps(self) -> tuple[int, ...]:
        """``reference_changes`` in integer nanoseconds of sim time (the stamps' unit)."""
        return tuple(round(t * NS_PER_S) for t in self.reference_changes)

    def problem_config(self, explicit=None) -> ProblemConfig:
        """The problem of ``problem`` / ``problem_set``; refuses explicit parameters that disagree with it.

        ``explicit``: names of the parameters given (nodes.problem_params.explicit_parameters);
        None = those that differ from their defaults.
        """
        problem = node_problem(self, explicit)
        if self.sampling_cost < 0:
            return problem
        return dataclasses.replace(problem, cost=dataclasses.replace(problem.cost, sampling_cost=self.sampling_cost))


def build_policy(cfg: ControllerParams, problem: ProblemConfig, tau_max=None):
    """The policy of ``cfg`` (with the tau_max provider ``problem.tau_max`` names), applying the adp fallback rule.

    ``tau_max`` replaces that provider (callable w_hat (N, 2) -> (N,) [s]).

    Returns
    -------
    (policy, fallback_reason): ``fallback_reason`` is None unless the tau_max policy replaced adp.

    Raises
    ------
    ModelFileError
        policy adp, the model is missing/bad and ``fallback`` is 'none' (the message says how to fall back).
    ConfigError
        Invalid provider or policy settings.
    """
    if tau_max is None:
        from selftrig_ros.core.problem import build_tau_max

        tau_max = build_tau_max(problem)
    common = dict(problem=problem, tau_max=tau_max, period=cfg.period, event_sigma=cfg.event_sigma,
                  event_epsilon=cfg.event_epsilon)
    if cfg.policy != "adp":
        return make_policy(cfg.policy, **common), None
    path = Path(cfg.model_path) if cfg.model_path else None  # None: the shipped network made for this problem
    try:
        value_fn, references = load_value_function(path, problem, tau_max)
    except (ModelFileError, OSError, ValueError) as exc:
        if cfg.fallback != "tau_max":
            raise ModelFileError(f"policy adp cannot load its model: {exc} "
                                 "(pass -p fallback:=tau_max to run the tau_max policy instead)") from exc
        return make_policy("tau_max", **common), f"adp model unusable, running tau_max: {exc}"
    return make_policy("adp", value_fn=value_fn, trained_references=references, **common), None


def load_value_function(path: Path | None, problem: ProblemConfig, tau_max):
    """(V(features (N, 5)) -> (N,), the references it was trained on or None) from a checkpoint
    written by core.artifacts.save_checkpoint.

    The model card must match ``problem`` (gains, cost, noise, domain, tau_min, tau_max) and
    ``tau_max`` (provider and table checksum): a network trained for another problem would
    otherwise steer the robot silently (core.models.load_value_network names the first mismatch).
    """
    from selftrig_ros.core.models import load_value_network, trained_references

    approximator, card = load_value_network(path, problem, tau_max)
    return approximator.predict, trained_references(card)


class TriggerController(ConfiguredNode):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("trigger_controller", ControllerParams, **node_kwargs)
        cfg = self.config
        self._problem = cfg.problem_config(explicit_parameters(self))
        # Validated in the on-set callback, applied in the post-set one.
        self._pending_policy: tuple[ControllerParams, ProblemConfig, Policy] | None = None
        self.policy, fallback_reason = build_policy(cfg, self._problem)
        self.diagnostics.set_status("policy", self.policy.name)
        self.diagnostics.set_status("sampling_cost", f"{self._problem.cost.sampling_cost:g}")
        if fallback_reason:
            self.diagnostics.set_status("fallback_reason", fallback_reason)
            self.diagnostics.warn(fallback_reason)
            self.get_logger().warning(fallback_reason)
        self.get_logger().info(f"policy {self.policy.name}")
        self._gate = MessageGate(self, self.diagnostics, max_future=cfg.max_future, max_age=cfg.max_age,
                                 on_time_reset=self._reset)
        self._reset("start")
        self._cmd_pub = self.create_publisher(TwistStamped, CMD_VEL, topic_qos(CMD_VEL))
        self._tau_pub = self.create_publisher(Vector3Stamped, TAU, topic_qos(TAU))
        # Latched with a history: a writer that keeps only its last sample replaces the schedules
        # a lagging reader (the recorder on a loaded machine) has not acknowledged yet; a late
        # joiner takes the last SCHEDULE_HISTORY in order (the plant and the filter use the newest).
        self._schedule_pub = self.create_publisher(Header, NEXT_TRANSMISSION,
                                                   topic_qos(NEXT_TRANSMISSION, latched_depth=SCHEDULE_HISTORY))
        self.create_subscription(PoseWithCovarianceStamped, ESTIMATE, self._on_estimate,
                                 topic_qos(ESTIMATE))
        self.create_subscription(TwistStamped, REFERENCE_MEASUREMENT, self._on_reference,
                                 topic_qos(REFERENCE_MEASUREMENT))
        self.create_subscription(Header, TRANSMISSION_LOST, self._on_lost, topic_qos(TRANSMISSION_LOST))
        self.readiness = Readiness(self, diagnostics=self.diagnostics, on_go=self._publish_initial_schedule)

    def check_parameters(self, config: ControllerParams) -> None:
        try:
            problem = config.problem_config(explicit_parameters(self))
        except ValueError as exc:
            raise ParameterError(f"invalid problem parameters: {exc}") from exc
        if not hasattr(self, "policy"):
            return  # start-up: __init__ builds the policy itself
        # A runtime change: build the new policy now, so that one which cannot be built (a
        # sampling cost outside the network's range, a missing model) is refused with the
        # reason, and the running policy stays in force; apply_parameters swaps it in.
        try:
            policy, fallback_reason = build_policy(config, problem)
        except (ModelFileError, ValueError) as exc:
            raise ParameterError(f"cannot switch to policy {config.policy!r} with sampling_cost "
                                 f"{problem.cost.sampling_cost:g}: {exc}") from exc
        if fallback_reason:
            raise ParameterError(f"policy {config.policy!r} is not usable here: {fallback_reason}")
        self._pending_policy = (config, problem, policy)

    def apply_parameters(self, config: ControllerParams) -> None:
        pending, self._pending_policy = self._pending_policy, None
        if pending is None or pending[0] != config:
            return
        _, self._problem, self.policy = pending
        self.diagnostics.set_status("policy", self.policy.name)
        self.diagnostics.set_status("sampling_cost", f"{self._problem.cost.sampling_cost:g}")
        self.get_logger().info(f"policy {self.policy.name}, sampling cost {self._problem.cost.sampling_cost:g} "
                               "from the next transmission on")

    def _reset(self, _topic: str) -> None:
        self._estimates: dict[int, np.ndarray] = {}
        self._references: dict[int, np.ndarray] = {}
        self._lost: set[int] = set()
        self._last_w_hat: np.ndarray | None = None
        self._last_decided = -1

    def _publish_initial_schedule(self) -> None:
        self._schedule_pub.publish(Header(stamp=to_stamp(0), frame_id=""))
        self.diagnostics.published(NEXT_TRANSMISSION)
        self.get_logger().info("go: initial schedule (t = 0) published")

    # ------------------------------------------------------------------ subscriptions

    def _on_estimate(self, msg: PoseWithCovarianceStamped) -> None:
        pose = msg.pose.pose
        stamp = self._gate.accept(ESTIMATE, msg.header, pose_values(pose) + tuple(msg.pose.covariance),
                                  ROBOT_FRAME)
        if stamp is None or not self._is_new(stamp, ESTIMATE):
            return
        self._estimates[stamp] = np.array([pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation)])
        self._decide_ready()

    def _on_reference(self, msg: TwistStamped) -> None:
        stamp = self._gate.accept(REFERENCE_MEASUREMENT, msg.header, twist_values(msg.twist),
                                  REFERENCE_FRAME)
        if stamp is None or not self._is_new(stamp, REFERENCE_MEASUREMENT):
            return
        self._references[stamp] = np.array([msg.twist.linear.x, msg.twist.angular.z])
        self._decide_ready()

    def _on_lost(self, msg: Header) -> None:
        stamp = self._gate.accept(TRANSMISSION_LOST, msg, (), ROBOT_FRAME)
        if stamp is not None and self._is_new(stamp, TRANSMISSION_LOST):
            self._lost.add(stamp)
            self._decide_ready()

    def _is_new(self, stamp: int, topic: str) -> bool:
        if stamp <= self._last_decided:
            self._gate.reject(topic, "already_decided", f"stamp {stamp / NS_PER_S:.6f} s")
            return False
        return True

    # ------------------------------------------------------------------ decisions

    def _decide_ready(self) -> None:
        for stamp in sorted(self._estimates):
            if stamp in self._references:
                self._last_w_hat = self._references[stamp]
            elif not (stamp in self._lost and self._last_w_hat is not None):
                continue
            self._decide(stamp, self._estimates[stamp], self._last_w_hat)
        # Everything up to the last decision is answered or superseded.
        for store in (self._estimates, self._references):
            for stamp in [s for s in store if s <= self._last_decided]:
                del store[stamp]
        self._lost = {s for s in self._lost if s > self._last_decided}

    def _decide(self, stamp: int, estimate: np.ndarray, w_hat: np.ndarray) -> None:
        # The held input does not depend on tau: send it first, so the robot does not wait for
        # the decision on the interval.
        self._last_decided = stamp
        header_stamp = to_stamp(stamp)
        u = held_input(self._problem, estimate, w_hat)
        cmd = TwistStamped()
        cmd.header.stamp, cmd.header.frame_id = header_stamp, ROBOT_FRAME
        cmd.twist.linear.x, cmd.twist.angular.z = float(u[0]), float(u[1])
        self._cmd_pub.publish(cmd)
        self.diagnostics.published(CMD_VEL)
        started = time.perf_counter()
        decision = self.policy.decide(estimate, w_hat)
        self.diagnostics.latency("decide_wall", time.perf_counter() - started)
        if not (math.isfinite(decision.tau) and decision.tau > 0):
            self._gate.reject(ESTIMATE, "policy_output_invalid", f"tau={decision.tau!r}")
            return
        if decision.info.get("far_field"):  # a bank's grid decided: the state left the members' region
            self.diagnostics.count("decisions_far_field")
        if decision.info.get("off_trained_references"):  # e.g. the (1, 1) bank on another segment
            self.diagnostics.count("decisions_off_trained_references")
            self.diagnostics.throttled_warning(
                "off_trained_references", f"w_hat ({w_hat[0]:g}, {w_hat[1]:g}) lies outside the references the value "
                "network was trained on: its intervals are not optimal there (README, the sampling-cost bank)")
        chosen = interval = round(decision.tau * NS_PER_S)
        if self.config.transmit_at_reference_changes:
            interval = int(until_reference_change(stamp, chosen, self.config.reference_change_stamps,
                                                  round(self._problem.tau_min * NS_PER_S)))
            if interval < chosen:
                self.diagnostics.count("intervals_cut_at_reference_change")
        tau_msg = Vector3Stamped()
        tau_msg.header.stamp = header_stamp
        tau_msg.vector.x, tau_msg.vector.y, tau_msg.vector.z = interval / NS_PER_S, decision.tau_max, self._problem.tau_min
        self._tau_pub.publish(tau_msg)
        self._schedule_pub.publish(Header(stamp=to_stamp(stamp + interval), frame_id=""))
        for topic in (TAU, NEXT_TRANSMISSION):
            self.diagnostics.published(topic)
        self.diagnostics.set_status("last_expected_cost", f"{decision.expected_cost:.6g}")


def main(args=None) -> int:
    return run_node(TriggerController, args, hostable=True)


if __name__ == "__main__":
    raise SystemExit(main())
