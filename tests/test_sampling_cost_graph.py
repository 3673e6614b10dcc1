"""The method's knob, live: `ros2 param set /trigger_controller sampling_cost` mid-run changes how
often the robot transmits, and the recorded bag shows it.

The graph runs the tradeoff problem on a constant (1, 1) reference with the shipped bank of
values for S in [0.001, 1000] on that segment (models/value_net_tradeoff_s.pt,
core.dp.approximators.cost_bank). It starts at S = 0.01, where the optimum transmits about 2.3 times
a second, and a parameter request switches it to S = 100, where transmitting at tau_max (0.83 s
at (1, 1): 1.2 per second) is optimal (README, the Pareto sweep). The transmissions are read back
from the bag by the recorder-independent reader (bag_series).
"""

from __future__ import annotations


import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402

from geometry_msgs.msg import Vector3Stamped  # noqa: E402

from rosutil import executable, private_context, run_beside  # noqa: E402
from selftrig_ros.bag_series import read_series  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, stamp_ns, topic_qos  # noqa: E402
from selftrig_ros.core.paths import default_models_dir  # noqa: E402
from selftrig_ros.launcher import GRAPH_NODES, Graph, run_overrides  # noqa: E402
from selftrig_ros.nodes.readiness import Readiness  # noqa: E402

pytestmark = pytest.mark.graph

DOMAIN_ID = 146
DURATION = 16.0
SWITCH_AT = 8.0  # sim seconds
PROBE_NAME = "sampling_cost_setter"
NETWORK = "value_net_tradeoff_s.pt"


class Setter(Node):
    """An observer of the handshake (so the run waits for it) that follows the transmissions and
    sends one parameter request, as `ros2 param set` does, once they pass SWITCH_AT."""

    def __init__(self, ctx) -> None:
        from rclpy.parameter_client import AsyncParameterClient

        super().__init__(PROBE_NAME, context=ctx)
        self.latest_ns = -1
        self.create_subscription(Vector3Stamped, "selftrig/measurement", self.on_measurement,
                                 topic_qos("selftrig/measurement"))
        self.readiness = Readiness(self)
        # Made at once, so the discovery of the service is not on the clock of the switch.
        self.client = AsyncParameterClient(self, "trigger_controller")
        self.future = None
        self.sent_after_ns: int | None = None

    def on_measurement(self, msg: Vector3Stamped) -> None:
        self.latest_ns = max(self.latest_ns, stamp_ns(msg.header.stamp))

    def step(self) -> None:
        from rclpy.parameter import Parameter

        if self.future is not None or not self.client.services_are_ready() or self.latest_ns < SWITCH_AT * NS_PER_S:
            return
        self.sent_after_ns = self.latest_ns
        self.future = self.client.set_parameters([Parameter("sampling_cost", value=100.0)])


def test_setting_the_sampling_cost_mid_run_changes_the_transmission_rate_in_the_bag(tmp_path):
    network = default_models_dir() / NETWORK
    assert network.is_file(), f"{network} is shipped with the package"
    for name in GRAPH_NODES + ("recorder",):
        executable(name)
    bag = tmp_path / "bag"
    overrides = run_overrides(duration=DURATION, real_time_factor=4.0, policy="adp", record=str(bag))
    problem = {"problem": "tradeoff"}
    overrides["trigger_controller"].update(problem, model_path=str(network), sampling_cost=0.01)
    overrides["particle_filter"] = dict(problem)
    overrides["reference_generator"] = {"schedule_starts": [0.0], "schedule_v": [1.0], "schedule_w": [1.0]}
    with private_context(DOMAIN_ID) as ctx:
        setter = Setter(ctx)
        graph = Graph(domain_id=DOMAIN_ID, log_dir=tmp_path / "logs", overrides=overrides,
                      nodes=("recorder",) + GRAPH_NODES, observers=(PROBE_NAME,))
        result, logs = run_beside(graph, setter, timeout=120.0, during=setter.step, wait_timeout=10.0)
    assert result.ok, f"{result.problems} {result.returncodes}\n" + "\n".join(f"--- {n}\n{t}" for n, t in logs.items())
    assert setter.future is not None and setter.future.done(), "the parameter request was never sent or answered"
    answer = setter.future.result().results[0]
    assert answer.successful, answer.reason

    transmissions = read_series(bag).measurement_t
    switch = setter.sent_after_ns / NS_PER_S
    # Rates over whole windows away from the start (the initial error) and the switch (the
    # decision in flight): [2, switch] at S = 0.01 and [switch + 1.5, end] at S = 100.
    cheap = np.count_nonzero((transmissions >= 2.0) & (transmissions < switch)) / (switch - 2.0)
    dear = np.count_nonzero(transmissions >= switch + 1.5) / (DURATION - switch - 1.5)
    intervals_after = np.diff(transmissions[transmissions >= switch + 1.5])
    # S = 0.01: the optimum transmits 2.3 times a second (tau* ~ 0.53 tau_max); S = 100: at
    # tau_max (0.83 s at (1, 1), 1.2 per second). The network's schedule must show both.
    assert cheap > 1.5 * dear, (cheap, dear, np.diff(transmissions))
    assert dear < 1.6 and cheap > 1.8, (cheap, dear)
    assert intervals_after.min() > 0.5, intervals_after
