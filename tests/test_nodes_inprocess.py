"""In-process node tests: parameters, exact transmission instants, watchdog, reference, rejects.

Each test runs its nodes in a private rclpy Context on this module's domain; a probe node plays
the missing parts of the graph (controller, reference, clock).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from rosutil import private_context, wait_for  # noqa: E402
from selftrig_ros.core.dynamics.reference import ReferenceSchedule, ReferenceTrajectory  # noqa: E402
from selftrig_ros.nodes.messages import (NS_PER_S, REFERENCE_FRAME, ROBOT_FRAME, WORLD_FRAME,  # noqa: E402
                                         stamp_ns, to_stamp, topic_qos)
from selftrig_ros.nodes.parameters import ParameterError  # noqa: E402
from selftrig_ros.nodes.plant_sim import PlantSim  # noqa: E402
from selftrig_ros.nodes.readiness import GO, Readiness  # noqa: E402
from selftrig_ros.nodes.reference_generator import ReferenceGenerator  # noqa: E402
from selftrig_ros.nodes.runtime import RunComplete, make_executor, spin_once  # noqa: E402

DOMAIN_ID = 53


@pytest.fixture
def ctx():
    with private_context(DOMAIN_ID) as context:
        yield context


def _executor(ctx, *nodes):
    executor = make_executor(context=ctx)
    for node in nodes:
        executor.add_node(node)
    return executor


def _spin(executor):
    return lambda: spin_once(executor, 0.01)


def _twist(stamp_ns_value: int, frame: str, v: float, w: float) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = to_stamp(stamp_ns_value), frame
    msg.twist.linear.x, msg.twist.angular.z = v, w
    return msg


class FakeController(Node):
    """Stands in for the generator and the controller: on "go" (nodes.readiness) the reference
    sample at t = 0 and the initial schedule, then it answers transmissions with given taus."""

    def __init__(self, ctx, taus: list[float], answers: int | None = None) -> None:
        super().__init__("fake_controller", context=ctx)
        self.taus = list(taus)
        self.answers = math.inf if answers is None else answers
        self.measurements: list[int] = []
        self.scheduled: list[int] = [0]
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", topic_qos("cmd_vel"))
        self.schedule_pub = self.create_publisher(Header, "selftrig/next_transmission",
                                                  topic_qos("selftrig/next_transmission"))
        self.pose_pub = self.create_publisher(PoseStamped, "reference/pose", topic_qos("reference/pose"))
        self.twist_pub = self.create_publisher(TwistStamped, "reference/twist", topic_qos("reference/twist"))
        self.create_subscription(Vector3Stamped, "selftrig/measurement", self.on_measurement,
                                 topic_qos("selftrig/measurement"))
        self.create_subscription(TwistStamped, "selftrig/reference_measurement", lambda _m: None,
                                 topic_qos("selftrig/reference_measurement"))
        self.readiness = Readiness(self, on_go=self.publish_startup_samples)

    def publish_startup_samples(self) -> None:
        pose = PoseStamped()
        pose.header.frame_id = WORLD_FRAME
        pose.pose.orientation.w = 1.0
        self.twist_pub.publish(_twist(0, REFERENCE_FRAME, 1.0, 0.0))
        self.pose_pub.publish(pose)
        self.schedule_pub.publish(Header(stamp=to_stamp(0)))

    def on_measurement(self, msg: Vector3Stamped) -> None:
        stamp = stamp_ns(msg.header.stamp)
        self.measurements.append(stamp)
        if len(self.measurements) > self.answers:
            return
        self.cmd_pub.publish(_twist(stamp, ROBOT_FRAME, 1.0, 0.5))
        tau = self.taus[(len(self.measurements) - 1) % len(self.taus)]
        self.scheduled.append(stamp + round(tau * NS_PER_S))
        self.schedule_pub.publish(Header(stamp=to_stamp(self.scheduled[-1])))


def _plant(ctx, **overrides) -> PlantSim:
    values = dict(real_time_factor=50.0, reference_max_age=0.0, startup_timeout=20.0, lockstep_timeout=5.0,
                  participants=["fake_controller"])
    values.update(overrides)
    return PlantSim(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def _say_go(executor, coordinator: Readiness, participant: str) -> None:
    """The test probe as the coordinator of the handshake: ``go`` once ``participant`` is matched."""
    wait_for(lambda: not coordinator.missing([participant]), 10.0, step=_spin(executor),
             what=f"the readiness of {participant}")
    coordinator.set_state(GO)


def _start(executor, plant: PlantSim, probe: FakeController) -> None:
    """Spin until the handshake is done and the plant has left its start-up phase."""
    wait_for(lambda: plant.phase != "startup", 20.0, step=_spin(executor), what="plant start-up")


# ------------------------------------------------------------------ parameters


def test_invalid_parameters_are_rejected_at_start_with_reasons(ctx):
    with pytest.raises(ParameterError, match="real_time_factor"):
        PlantSim(context=ctx, parameter_overrides=[Parameter("real_time_factor", value=-1.0)])
    with pytest.raises(ParameterError, match="lockstep"):
        PlantSim(context=ctx, parameter_overrides=[Parameter("lockstep", value="yes")])
    with pytest.raises(ParameterError, match="initial_pose"):
        PlantSim(context=ctx, parameter_overrides=[Parameter("initial_pose", value=[0.0, 1.0])])
    with pytest.raises(ParameterError, match="equal lengths"):
        ReferenceGenerator(context=ctx, parameter_overrides=[Parameter("schedule_v", value=[1.0, 2.0])])
    with pytest.raises(ParameterError, match="begin at 0"):
        ReferenceGenerator(context=ctx, parameter_overrides=[
            Parameter("schedule_starts", value=[1.0, 2.0, 3.0])])


def test_use_sim_time_is_an_ordinary_parameter_fixed_for_the_run(ctx):
    from selftrig_ros.nodes.trigger_controller import TriggerController

    with pytest.raises(ParameterError, match="use_sim_time=true: plant_sim owns sim time"):
        PlantSim(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    controller = TriggerController(context=ctx, parameter_overrides=[
        Parameter("use_sim_time", value=False), Parameter("policy", value="tau_max"),
        Parameter("problem_set", value="tau_max=constant:0.25")])
    try:
        assert not controller.get_clock().ros_time_is_active, "use_sim_time false was overridden"
        result = controller.set_parameters([Parameter("use_sim_time", value=True)])[0]
        assert not result.successful and "cannot change at runtime" in result.reason
        assert not controller.get_clock().ros_time_is_active
    finally:
        controller.destroy_node()


def test_invalid_parameters_are_rejected_at_runtime_and_valid_ones_applied(ctx):
    plant = _plant(ctx)
    try:
        result = plant.set_parameters([Parameter("real_time_factor", value=-2.0)])[0]
        assert not result.successful and "real_time_factor" in result.reason
        result = plant.set_parameters([Parameter("seed", value=7)])[0]
        assert not result.successful and "read-only" in result.reason
        result = plant.set_parameters([Parameter("drop_probability", value=1.0)])[0]
        assert not result.successful and "drop_probability" in result.reason
        assert plant.config.real_time_factor == 50.0 and plant.config.drop_probability == 0.0
        result = plant.set_parameters([Parameter("drop_probability", value=0.25)])[0]
        assert result.successful
        assert plant.config.drop_probability == 0.25
        assert plant.diagnostics.counters["parameter_changes_applied"] == 1
        assert all(robot.sensor._drop_probability == 0.25 for robot in plant.robots)
    finally:
        plant.destroy_node()


def test_the_particle_count_changes_at_runtime_within_its_range(ctx):
    from selftrig_ros.nodes.particle_filter import ParticleFilterNode

    pf = ParticleFilterNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                              Parameter("n_particles", value=200)])
    try:
        result = pf.set_parameters([Parameter("n_particles", value=1)])[0]
        assert not result.successful and "n_particles" in result.reason
        assert pf._filter.settings.n_particles == 200
        result = pf.set_parameters([Parameter("n_particles", value=500)])[0]
        assert result.successful and pf._filter.settings.n_particles == 500
        assert pf.diagnostics.counters["parameter_changes_applied"] == 1
    finally:
        pf.destroy_node()


# ------------------------------------------------------------------ plant_sim


def test_plant_transmits_exactly_at_the_scheduled_instants(ctx):
    plant = _plant(ctx, duration=3.0)
    probe = FakeController(ctx, taus=[0.137, 0.29, 0.0731, 0.41])
    executor = _executor(ctx, plant, probe)
    try:
        _start(executor, plant, probe)
        with pytest.raises(RunComplete):
            wait_for(lambda: False, 30.0, step=_spin(executor), what="the plant's end of run")
        spin_once(executor, 0.05)
        sent = [t for t, _scheduled in plant.robots[0].transmissions]
        assert len(sent) > 8
        assert sent == probe.scheduled[: len(sent)], "transmission instants differ from the schedule"
        assert probe.measurements == sent
        assert all(scheduled for _t, scheduled in plant.robots[0].transmissions)
        assert plant.t_ns == 3 * NS_PER_S
        assert "fallback_transmissions" not in plant.diagnostics.counters
    finally:
        executor.shutdown()
        plant.destroy_node()
        probe.destroy_node()


def test_plant_sleeps_between_events_and_keeps_clock_to_its_grid(ctx, monkeypatch):
    """At real time the tick wakes per event, not every tick_period; /clock is its grid, each instant once."""
    running_ticks = []
    tick = PlantSim._tick

    def counted_tick(self):
        if self.phase != "startup":
            running_ticks.append(self.t_ns)
        tick(self)

    monkeypatch.setattr(PlantSim, "_tick", counted_tick)
    plant = _plant(ctx, duration=0.6, real_time_factor=1.0, clock_rate=20.0, pose_rate=10.0)
    probe = FakeController(ctx, taus=[0.137, 0.29])
    clock_stamps = []
    probe.create_subscription(ClockMsg, "/clock", lambda msg: clock_stamps.append(stamp_ns(msg.clock)),
                              topic_qos("/clock", depth=1000))
    executor = _executor(ctx, plant, probe)
    try:
        _start(executor, plant, probe)
        with pytest.raises(RunComplete):
            wait_for(lambda: False, 30.0, step=_spin(executor), what="the plant's end of run")
        wait_for(lambda: clock_stamps and clock_stamps[-1] == 600_000_000, 5.0, step=_spin(executor),
                 what="the last /clock")
        running = [s for s in clock_stamps if s > 0]
        # The grid, each instant once; none at the transmissions (reference_max_age 0: no reference wait).
        assert running == list(range(50_000_000, 600_000_001, 50_000_000)), running
        assert any(t % 50_000_000 for t, _scheduled in plant.robots[0].transmissions)
        # Events in 0.6 s: 13 clock instants, 4 transmissions (each ended by two answers) and the
        # end; polling every tick_period (2 ms) would take about 300 ticks.
        assert len(running_ticks) <= 60, f"{len(running_ticks)} ticks in 0.6 s at real time"
    finally:
        executor.shutdown()
        plant.destroy_node()
        probe.destroy_node()


def test_watchdog_stops_the_robot_when_commands_stop(ctx):
    plant = _plant(ctx, duration=5.0, watchdog_timeout=0.2, lockstep_timeout=0.05, fallback_interval=0.5)
    probe = FakeController(ctx, taus=[0.3], answers=2)
    executor = _executor(ctx, plant, probe)
    try:
        _start(executor, plant, probe)
        wait_for(lambda: plant.robots[0].watchdog_stopped, 30.0, step=_spin(executor), what="the watchdog")
        last_answered = probe.measurements[1]
        assert plant.t_ns >= last_answered + 0.2 * NS_PER_S
        assert plant.robots[0].u.tolist() == [0.0, 0.0]
        pose = plant.robots[0].pose.copy()
        wait_for(lambda: plant.t_ns > last_answered + 1.5 * NS_PER_S, 30.0, step=_spin(executor), what="time")
        np.testing.assert_array_equal(plant.robots[0].pose, pose)
        counters = plant.diagnostics.counters
        assert counters["watchdog_stops"] >= 1
        assert counters["fallback_transmissions"] >= 1, "no schedule: the plant falls back to fallback_interval"
        fallback_times = [t for t, scheduled in plant.robots[0].transmissions if not scheduled]
        assert fallback_times[0] == probe.scheduled[2] + 0.5 * NS_PER_S
    finally:
        executor.shutdown()
        plant.destroy_node()
        probe.destroy_node()


def test_plant_rejects_and_counts_malformed_messages_without_crashing(ctx):
    plant = _plant(ctx, duration=2.0)
    probe = FakeController(ctx, taus=[0.2])
    executor = _executor(ctx, plant, probe)
    try:
        _start(executor, plant, probe)
        probe.cmd_pub.publish(_twist(0, ROBOT_FRAME, math.nan, 0.0))
        probe.cmd_pub.publish(_twist(0, "map", 1.0, 0.0))
        probe.cmd_pub.publish(_twist(100 * NS_PER_S, ROBOT_FRAME, 1.0, 0.0))
        counters = plant.diagnostics.counters
        wait_for(lambda: all(f"rejected/cmd_vel/{reason}" in counters
                             for reason in ("non_finite", "wrong_frame", "future_stamp")),
                 10.0, step=_spin(executor), what="the rejects to be counted")
        with pytest.raises(RunComplete):
            wait_for(lambda: False, 30.0, step=_spin(executor), what="the plant's end of run")
        assert all(np.isfinite(plant.robots[0].pose))
        assert plant.diagnostics.snapshot()["rejected/cmd_vel/non_finite"] == "1"
    finally:
        executor.shutdown()
        plant.destroy_node()
        probe.destroy_node()


# ------------------------------------------------------------------ reference_generator


def test_reference_generator_publishes_the_schedule_exactly(ctx):
    overrides = [Parameter("schedule_starts", value=[0.0, 0.3]), Parameter("schedule_v", value=[1.0, 2.0]),
                 Parameter("schedule_w", value=[0.5, -0.5]), Parameter("seed", value=11), Parameter("rate", value=20.0),
                 Parameter("use_sim_time", value=True)]
    generator = ReferenceGenerator(context=ctx, parameter_overrides=overrides)
    probe = Node("reference_probe", context=ctx)
    samples: dict[int, dict] = {}
    probe.create_subscription(PoseStamped, "reference/pose",
                              lambda m: samples.setdefault(stamp_ns(m.header.stamp), {}).update(pose=m), 100)
    probe.create_subscription(TwistStamped, "reference/twist",
                              lambda m: samples.setdefault(stamp_ns(m.header.stamp), {}).update(twist=m), 100)
    clock = probe.create_publisher(ClockMsg, "/clock", 10)
    coordinator = Readiness(probe, coordinator=True)  # the probe stands in for the plant
    executor = _executor(ctx, generator, probe)
    try:
        _say_go(executor, coordinator, "reference_generator")
        wait_for(lambda: 0 in samples and len(samples[0]) == 2, 10.0, step=_spin(executor), what="the t = 0 sample")
        times = [round(k * 0.05 * NS_PER_S) for k in range(1, 13)]
        for t in times:
            clock.publish(ClockMsg(clock=to_stamp(t)))
            wait_for(lambda: t in samples and len(samples[t]) == 2, 10.0, step=_spin(executor),
                     what=f"the sample at {t} ns")
        expected = ReferenceTrajectory(schedule=ReferenceSchedule(starts=(0.0, 0.3), velocities=((1.0, 0.5), (2.0, -0.5))),
                                       horizon=3600.0, rng=np.random.default_rng(11))
        for t in [0] + times:
            pose, twist = samples[t]["pose"], samples[t]["twist"]
            assert pose.header.frame_id == WORLD_FRAME and twist.header.frame_id == REFERENCE_FRAME
            want_pose = expected.pose(t / NS_PER_S)[0]
            want_velocity = expected.velocity(t / NS_PER_S)[0]
            yaw = 2.0 * math.atan2(pose.pose.orientation.z, pose.pose.orientation.w)
            np.testing.assert_allclose([pose.pose.position.x, pose.pose.position.y], want_pose[:2], atol=1e-12)
            assert math.isclose(math.remainder(yaw - want_pose[2], 2 * math.pi), 0.0, abs_tol=1e-12)
            np.testing.assert_allclose([twist.twist.linear.x, twist.twist.angular.z], want_velocity, atol=0)
            nominal = (1.0, 0.5) if t < 0.3 * NS_PER_S else (2.0, -0.5)
            assert np.all(np.abs(np.array([twist.twist.linear.x, twist.twist.angular.z]) - nominal) <= 0.15)
    finally:
        executor.shutdown()
        generator.destroy_node()
        probe.destroy_node()


# ------------------------------------------------------------------ particle_filter


def test_particle_filter_rejects_malformed_measurements_and_filters_valid_ones(ctx):
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from selftrig_ros.nodes.particle_filter import ParticleFilterNode

    pf = ParticleFilterNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                              Parameter("n_particles", value=200)])
    probe = Node("pf_probe", context=ctx)
    estimates = []
    probe.create_subscription(PoseWithCovarianceStamped, "selftrig/estimate", estimates.append, 10)
    meas_pub = probe.create_publisher(Vector3Stamped, "selftrig/measurement", 10)
    ref_pub = probe.create_publisher(TwistStamped, "selftrig/reference_measurement", 10)
    clock = probe.create_publisher(ClockMsg, "/clock", 10)
    executor = _executor(ctx, pf, probe)

    def measurement(frame, x):
        msg = Vector3Stamped()
        msg.header.frame_id = frame
        msg.vector.x, msg.vector.y, msg.vector.z = x
        return msg

    try:
        wait_for(lambda: pf.count_subscribers("selftrig/estimate") and meas_pub.get_subscription_count(), 10.0,
                 step=_spin(executor), what="discovery")
        clock.publish(ClockMsg(clock=to_stamp(0)))
        meas_pub.publish(measurement(ROBOT_FRAME, (math.nan, 0.0, 0.0)))
        meas_pub.publish(measurement("odom", (0.1, 0.0, 0.0)))
        counters = pf.diagnostics.counters
        wait_for(lambda: "rejected/selftrig/measurement/non_finite" in counters
                 and "rejected/selftrig/measurement/wrong_frame" in counters, 10.0, step=_spin(executor),
                 what="the rejects")
        assert estimates == []
        meas_pub.publish(measurement(ROBOT_FRAME, (0.1, -0.2, 0.05)))
        ref_pub.publish(_twist(0, REFERENCE_FRAME, 1.0, 1.0))
        wait_for(lambda: len(estimates) == 1, 10.0, step=_spin(executor), what="the first estimate")
        est = estimates[0]
        assert est.header.frame_id == ROBOT_FRAME and stamp_ns(est.header.stamp) == 0
        assert abs(est.pose.pose.position.x - 0.1) <= 0.15 and abs(est.pose.pose.position.y + 0.2) <= 0.15
        covariance = np.asarray(est.pose.covariance).reshape(6, 6)
        assert covariance[0, 0] > 0 and covariance[5, 5] > 0 and covariance[2, 2] == 0
    finally:
        executor.shutdown()
        pf.destroy_node()
        probe.destroy_node()


class FilterProbe(Node):
    """Plays plant and controller for a particle_filter node; records (stamp, wall time) of its estimates."""

    def __init__(self, ctx) -> None:
        from geometry_msgs.msg import PoseWithCovarianceStamped

        super().__init__("pf_probe", context=ctx)
        self.arrivals: list[tuple[int, float]] = []
        self.create_subscription(PoseWithCovarianceStamped, "selftrig/estimate",
                                 lambda msg: self.arrivals.append((stamp_ns(msg.header.stamp), time.monotonic())), 10)
        self.meas_pub = self.create_publisher(Vector3Stamped, "selftrig/measurement", 10)
        self.ref_pub = self.create_publisher(TwistStamped, "selftrig/reference_measurement", 10)
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", 10)
        self.schedule_pub = self.create_publisher(Header, "selftrig/next_transmission",
                                                  topic_qos("selftrig/next_transmission"))
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", 10)

    def matched(self) -> bool:
        return all(p.get_subscription_count() for p in (self.meas_pub, self.ref_pub, self.cmd_pub, self.schedule_pub))

    def transmit(self, t_ns: int, *, reference: bool = True) -> float:
        """/clock, y_hat and (unless ``reference`` is False) w_hat_p at ``t_ns``; returns the wall time."""
        self.clock_pub.publish(ClockMsg(clock=to_stamp(t_ns)))
        msg = Vector3Stamped()
        msg.header.stamp, msg.header.frame_id = to_stamp(t_ns), ROBOT_FRAME
        msg.vector.x, msg.vector.y = 0.1, -0.2
        self.meas_pub.publish(msg)
        if reference:
            self.ref_pub.publish(_twist(t_ns, REFERENCE_FRAME, 1.0, 1.0))
        return time.monotonic()


@pytest.fixture
def filter_and_probe(ctx):
    """A particle_filter (200 particles, command_wait 0.3 s) and its FilterProbe, matched, with a spin step."""
    from selftrig_ros.nodes.particle_filter import ParticleFilterNode

    pf = ParticleFilterNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                              Parameter("n_particles", value=200),
                                                              Parameter("command_wait", value=0.3)])
    probe = FilterProbe(ctx)
    executor = _executor(ctx, pf, probe)
    try:
        wait_for(probe.matched, 10.0, step=_spin(executor), what="discovery")
        yield pf, probe, _spin(executor)
    finally:
        executor.shutdown()
        pf.destroy_node()
        probe.destroy_node()


def test_particle_filter_waits_for_a_missing_command_then_uses_prepared_predictions(filter_and_probe):
    """The command wait is a one-shot timer; a scheduled interval is predicted before its measurement."""
    pf, probe, spin = filter_and_probe
    arrivals = probe.arrivals
    probe.transmit(0)
    wait_for(lambda: len(arrivals) == 1, 10.0, step=spin, what="the first estimate")
    sent = probe.transmit(500_000_000)  # no command answered t = 0
    wait_for(lambda: len(arrivals) == 2, 10.0, step=spin, what="the estimate after the wait")
    assert arrivals[1][0] == 500_000_000 and arrivals[1][1] - sent >= 0.3
    assert pf.diagnostics.counters["missing_commands"] == 1
    probe.cmd_pub.publish(_twist(500_000_000, ROBOT_FRAME, 1.2, 0.9))
    probe.schedule_pub.publish(Header(stamp=to_stamp(900_000_000)))
    wait_for(lambda: pf._prepared_for == 900_000_000, 10.0, step=spin, what="the prepared prediction")
    probe.transmit(900_000_000)
    wait_for(lambda: len(arrivals) == 3, 10.0, step=spin, what="the scheduled estimate")
    assert pf.diagnostics.status["prepared_predictions"] == "used 1, discarded 0"
    assert pf.diagnostics.counters["missing_commands"] == 1


def test_particle_filter_estimates_without_waiting_for_the_reference_measurement(filter_and_probe):
    """w_hat_p of t_i is for the next interval: the estimate of t_i does not wait for it."""
    pf, probe, spin = filter_and_probe
    arrivals = probe.arrivals
    probe.transmit(0, reference=False)
    wait_for(lambda: len(arrivals) == 1, 10.0, step=spin, what="the first estimate, before w_hat_p")
    probe.ref_pub.publish(_twist(0, REFERENCE_FRAME, 1.0, 1.0))
    probe.cmd_pub.publish(_twist(0, ROBOT_FRAME, 1.0, 0.5))
    wait_for(lambda: pf._w_hat_prev is not None and pf._command[0] == 0, 10.0, step=spin,
             what="the inputs of the first interval")
    sent = probe.transmit(500_000_000, reference=False)
    wait_for(lambda: len(arrivals) == 2, 10.0, step=spin, what="the second estimate")
    assert arrivals[1][0] == 500_000_000 and arrivals[1][1] - sent < 0.3, "the estimate waited"
    probe.cmd_pub.publish(_twist(500_000_000, ROBOT_FRAME, 1.0, 0.5))
    sent = probe.transmit(900_000_000, reference=False)  # w_hat_p of t = 0.5 s never came: wait, use the last
    wait_for(lambda: len(arrivals) == 3, 10.0, step=spin, what="the third estimate")
    assert arrivals[2][1] - sent >= 0.3
    counters = pf.diagnostics.counters
    assert counters["missing_references"] == 1 and "missing_commands" not in counters


# ------------------------------------------------------------------ trigger_controller


class _ConstantTauMax:
    """tau_max = 0.25 s everywhere (stands in for core.stability.taumax in these tests)."""

    name = "constant"

    def __call__(self, w_hat):
        return np.full(np.atleast_2d(w_hat).shape[0], 0.25)

    def describe(self):
        return {"name": self.name, "parameters": {"value": 0.25}}


def test_adp_without_model_fails_fast_unless_fallback_tau_max(tmp_path):
    from selftrig_ros.core.errors import ModelFileError
    from selftrig_ros.nodes.trigger_controller import ControllerParams, build_policy

    missing = str(tmp_path / "nope.pt")
    cfg = ControllerParams(policy="adp", model_path=missing)
    with pytest.raises(ModelFileError, match="fallback:=tau_max") as info:
        build_policy(cfg, cfg.problem_config(), tau_max=_ConstantTauMax())
    assert missing in str(info.value)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelFileError):
        build_policy(ControllerParams(policy="adp", model_path=str(tmp_path / "bad.pt")), cfg.problem_config(),
                     tau_max=_ConstantTauMax())
    cfg = ControllerParams(policy="adp", model_path=missing, fallback="tau_max")
    policy, reason = build_policy(cfg, cfg.problem_config(), tau_max=_ConstantTauMax())
    assert policy.name == "tau_max" and missing in reason
    decision = policy.decide(np.array([0.1, 0.0, 0.0]), np.array([1.0, 1.0]))
    assert decision.tau == 0.25


def test_controller_answers_an_estimate_with_command_and_schedule(ctx):
    pytest.importorskip("selftrig_ros.core.stability.taumax")
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from selftrig_ros.nodes.trigger_controller import TriggerController

    controller = TriggerController(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
        Parameter("policy", value="tau_max"), Parameter("problem_set", value="tau_max=constant:0.25")])
    probe = Node("controller_probe", context=ctx)
    commands, schedules = [], []
    probe.create_subscription(TwistStamped, "cmd_vel", commands.append, 10)
    probe.create_subscription(Header, "selftrig/next_transmission",
                              lambda m: schedules.append(stamp_ns(m.stamp)), topic_qos("selftrig/next_transmission"))
    est_pub = probe.create_publisher(PoseWithCovarianceStamped, "selftrig/estimate", 10)
    ref_pub = probe.create_publisher(TwistStamped, "selftrig/reference_measurement", 10)
    clock = probe.create_publisher(ClockMsg, "/clock", 10)
    coordinator = Readiness(probe, coordinator=True)
    executor = _executor(ctx, controller, probe)
    try:
        _say_go(executor, coordinator, "trigger_controller")
        wait_for(lambda: schedules == [0], 10.0, step=_spin(executor), what="the initial schedule")
        t = 2 * NS_PER_S
        clock.publish(ClockMsg(clock=to_stamp(t)))
        estimate = PoseWithCovarianceStamped()
        estimate.header.stamp, estimate.header.frame_id = to_stamp(t), ROBOT_FRAME
        estimate.pose.pose.position.x = 0.2
        estimate.pose.pose.orientation.w = 1.0
        bad = PoseWithCovarianceStamped()
        bad.header = estimate.header
        bad.pose.pose.orientation.w = math.inf
        wait_for(lambda: controller.get_clock().now().nanoseconds == t, 10.0, step=_spin(executor), what="clock")
        est_pub.publish(bad)
        est_pub.publish(estimate)
        ref_pub.publish(_twist(t, REFERENCE_FRAME, 1.0, 1.0))
        wait_for(lambda: commands and len(schedules) == 2, 10.0, step=_spin(executor), what="the decision")
        assert controller.diagnostics.counters["rejected/selftrig/estimate/non_finite"] == 1
        assert stamp_ns(commands[0].header.stamp) == t
        assert schedules[1] == t + 250_000_000
        assert commands[0].twist.linear.x == pytest.approx(1.0 + 1.5 * 0.2)  # v_r cos 0 + k1 x1
    finally:
        executor.shutdown()
        controller.destroy_node()
        probe.destroy_node()


def test_controller_transmits_at_reference_changes_when_asked(ctx):
    pytest.importorskip("selftrig_ros.core.stability.taumax")
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from selftrig_ros.nodes.trigger_controller import TriggerController

    controller = TriggerController(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
        Parameter("policy", value="tau_max"), Parameter("problem_set", value="tau_max=constant:0.25"),
        Parameter("reference_changes", value=[1.83, 8.8])])
    probe = Node("controller_probe", context=ctx)
    schedules, taus = [], []
    probe.create_subscription(Header, "selftrig/next_transmission",
                              lambda m: schedules.append(stamp_ns(m.stamp)), topic_qos("selftrig/next_transmission"))
    probe.create_subscription(Vector3Stamped, "selftrig/tau", lambda m: taus.append(m.vector.x), topic_qos("selftrig/tau"))
    est_pub = probe.create_publisher(PoseWithCovarianceStamped, "selftrig/estimate", 10)
    ref_pub = probe.create_publisher(TwistStamped, "selftrig/reference_measurement", 10)
    clock = probe.create_publisher(ClockMsg, "/clock", 10)
    coordinator = Readiness(probe, coordinator=True)
    executor = _executor(ctx, controller, probe)

    def transmission(t: int) -> None:
        clock.publish(ClockMsg(clock=to_stamp(t)))
        wait_for(lambda: controller.get_clock().now().nanoseconds == t, 10.0, step=_spin(executor), what="clock")
        estimate = PoseWithCovarianceStamped()
        estimate.header.stamp, estimate.header.frame_id = to_stamp(t), ROBOT_FRAME
        estimate.pose.pose.orientation.w = 1.0
        count = len(schedules)
        est_pub.publish(estimate)
        ref_pub.publish(_twist(t, REFERENCE_FRAME, 1.0, 1.0))
        wait_for(lambda: len(schedules) == count + 1, 10.0, step=_spin(executor), what=f"the decision at {t} ns")

    try:
        _say_go(executor, coordinator, "trigger_controller")
        wait_for(lambda: schedules == [0], 10.0, step=_spin(executor), what="the initial schedule")
        transmission(1_700_000_000)  # off: tau_max, across the change at 1.83 s
        assert schedules[-1] == 1_950_000_000
        result = controller.set_parameters([Parameter("transmit_at_reference_changes", value=True)])[0]
        assert result.successful, result.reason
        transmission(1_710_000_000)  # on: cut at 1.83 s, and selftrig/tau says so
        assert schedules[-1] == 1_830_000_000 and taus[-1] == pytest.approx(0.12)
        transmission(1_825_000_000)  # closer than tau_min: the earliest transmission after it
        assert schedules[-1] == 1_835_000_000
        transmission(2_000_000_000)  # no change within tau_max: unchanged
        assert schedules[-1] == 2_250_000_000
        assert controller.diagnostics.counters["intervals_cut_at_reference_change"] == 2
        result = controller.set_parameters([Parameter("reference_changes", value=[8.8, 1.83])])[0]
        assert not result.successful and "increasing" in result.reason
    finally:
        executor.shutdown()
        controller.destroy_node()
        probe.destroy_node()


def _conditioned_network(directory, problem):
    """A tiny value network conditioned on S in [1e-3, 1e3] for ``problem`` (seconds to train)."""
    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.problem import build_tau_max
    from selftrig_ros.core.dp.value_iteration import TrainingConfig, model_card, train_value_function

    tau_max = build_tau_max(problem)
    config = TrainingConfig(max_steps=3, batch_size=32, probe_states=32, sampling_cost_range=(1e-3, 1e3),
                            cost_groups=2, approximator={"kind": "mlp", "output_scale": 10.0, "hidden": 8})
    result = train_value_function(problem=problem, tau_max=tau_max, config=config)
    path = directory / "conditioned.pt"
    save_checkpoint(path, result.approximator, model_card(problem=problem, tau_max=tau_max, config=config,
                                                          result=result))
    return path


def test_controller_takes_sampling_cost_and_policy_changes_at_runtime(ctx, tmp_path):
    from selftrig_ros.core.problem import load_problem
    from selftrig_ros.nodes.trigger_controller import TriggerController

    problem = load_problem("tradeoff", ["tau_max=constant:0.25"])
    model = _conditioned_network(tmp_path, problem)
    controller = TriggerController(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True),
        Parameter("problem", value="tradeoff"), Parameter("problem_set", value="tau_max=constant:0.25"),
        Parameter("model_path", value=str(model))])
    try:
        assert controller.policy.name == "adp" and controller._problem.cost.sampling_cost == 0.01
        state = np.array([[0.3, -0.2, 0.1]]), np.array([[1.0, 1.0]])
        before = controller.policy._value_fn(np.column_stack(state))[0]
        result = controller.set_parameters([Parameter("sampling_cost", value=5.0)])[0]
        assert result.successful, result.reason
        assert controller._problem.cost.sampling_cost == 5.0 and controller.policy.name == "adp"
        # the floor S / (1 - gamma^tau_max) moved with S: the network answers for the new cost
        assert controller.policy._value_fn(np.column_stack(state))[0] > before + 100
        result = controller.set_parameters([Parameter("sampling_cost", value=5e4)])[0]
        assert not result.successful and "outside the range" in result.reason and "50000" in result.reason
        assert controller._problem.cost.sampling_cost == 5.0
        result = controller.set_parameters([Parameter("policy", value="periodic"), Parameter("period", value=0.1)])[0]
        assert result.successful
        assert controller.policy.name == "periodic" and controller.policy.period == 0.1
        # rclpy sets a list one parameter at a time: policy, then period
        assert controller.diagnostics.counters["parameter_changes_applied"] == 3
        assert controller.diagnostics.counters["parameter_changes_rejected"] == 1
        result = controller.set_parameters([Parameter("k1", value=2.0)])[0]
        assert not result.successful and "read-only" in result.reason
    finally:
        controller.destroy_node()


# ------------------------------------------------------------------ config and launch files


def test_params_yaml_matches_the_node_parameters_and_launch_file_compiles():
    import dataclasses
    import py_compile

    import yaml

    from selftrig_ros.nodes.particle_filter import FilterParams
    from selftrig_ros.nodes.plant_sim import PlantParams
    from selftrig_ros.nodes.reference_generator import ReferenceParams
    from selftrig_ros.nodes.robot_bridge import BridgeParams
    from selftrig_ros.nodes.trigger_controller import ControllerParams

    package = Path(__file__).resolve().parents[1] / "src" / "selftrig_ros"
    py_compile.compile(str(package / "launch" / "selftrig.launch.py"), doraise=True,
                       cfile=str(Path(__file__).resolve().parents[1] / "build" / "launch_check.pyc"))
    from selftrig_ros.core.problem import NODE_PARAMETERS

    sections = yaml.safe_load((package / "config" / "selftrig.yaml").read_text())
    for node, params in (("plant_sim", PlantParams), ("reference_generator", ReferenceParams),
                         ("particle_filter", FilterParams), ("trigger_controller", ControllerParams),
                         ("robot_bridge", BridgeParams)):
        values = dict(sections[f"/**/{node}"]["ros__parameters"])
        # rclpy's own parameter: sim time everywhere but in the plant, which owns it.
        assert values.pop("use_sim_time", False) is (node != "plant_sim"), node
        assert values.pop("executor") in ("single", "events"), node  # the base class's (nodes.parameters)
        fields = {f.name: f for f in dataclasses.fields(params)}
        # Nodes with a `problem` parameter take those fields from the problem: the file leaves them out.
        checked = set(NODE_PARAMETERS) & set(fields) if "problem" in fields else set()
        assert set(values) == set(fields) - checked, node
        for name, value in values.items():
            default = fields[name].default
            assert type(value) is (list if isinstance(default, tuple) else type(default)), f"{node}.{name}"
    assert "/**/recorder" in sections


def test_after_a_stop_only_the_recorder_runs_its_callbacks(monkeypatch):
    """New work after SIGINT/SIGTERM can block the stop (a publish holds the GIL in DDS), so
    callbacks do nothing then; the recorder's still run: it drains what is queued into the bag."""
    import signal
    from types import SimpleNamespace

    from selftrig_ros.nodes import runtime
    from selftrig_ros.nodes.parameters import ConfiguredNode
    from selftrig_ros.nodes.recorder import RecorderNode

    calls: list[str] = []
    node = SimpleNamespace(callback_error=None, drains_after_stop=ConfiguredNode.drains_after_stop)
    recorder = SimpleNamespace(callback_error=None, drains_after_stop=RecorderNode.drains_after_stop)
    work, drain = runtime.relay_errors(node, lambda: calls.append("work")), runtime.relay_errors(
        recorder, lambda: calls.append("drain"))
    monkeypatch.setattr(runtime, "_stop_signal", None)
    work(), drain()
    assert calls == ["work", "drain"]
    monkeypatch.setattr(runtime, "_stop_signal", signal.SIGTERM)
    work(), drain()
    assert calls == ["work", "drain", "drain"]
