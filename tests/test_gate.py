"""MessageGate's stamp checks against the node clock, in process (no graph)."""

from __future__ import annotations

import pytest

from rosutil import private_context

DOMAIN_ID = 48
CLOCK_NS = 10_000_000_000  # the receiver's clock: 10 s of sim time


@pytest.fixture
def gate_and_diagnostics():
    import rclpy

    from selftrig_ros.nodes.diagnostics import Diagnostics
    from selftrig_ros.nodes.gate import RECEIVER_MAX_FUTURE_S, MessageGate

    with private_context(DOMAIN_ID) as context:
        node = rclpy.create_node("gate_probe", context=context)
        try:
            diagnostics = Diagnostics(node)
            gate = MessageGate(node, diagnostics, max_future=RECEIVER_MAX_FUTURE_S, max_age=5.0,
                               now_ns=lambda: CLOCK_NS)
            yield gate, diagnostics
        finally:
            node.destroy_node()


def _header(seconds: float):
    from std_msgs.msg import Header

    from selftrig_ros.nodes.messages import to_stamp

    return Header(stamp=to_stamp(round(seconds * 1e9)), frame_id="odom")


def test_a_stamp_ahead_of_a_lagging_clock_is_accepted_and_its_lead_reported(gate_and_diagnostics):
    """The particle filter's clock once read 19.21 s when the measurement of 19.324 s came (lost
    best-effort /clock samples); a lead of that size is accepted, and shows in /diagnostics."""
    gate, diagnostics = gate_and_diagnostics
    assert gate.accept("m", _header(10.114), (1.0,), "odom") == 10_114_000_000
    values = diagnostics.snapshot()
    assert float(values["latency/clock_lead/m/max_s"]) == pytest.approx(0.114)
    assert "rejected/m/future_stamp" not in values


@pytest.mark.parametrize("lead_s", [1.001, 10.0, 1.7e9 - 10.0])  # just beyond, a fault, wall-time stamps
def test_a_stamp_beyond_the_bound_or_on_another_clock_is_rejected(gate_and_diagnostics, lead_s):
    gate, diagnostics = gate_and_diagnostics
    assert gate.accept("m", _header(10.0 + lead_s), (1.0,), "odom") is None
    assert diagnostics.snapshot()["rejected/m/future_stamp"] == "1"


def test_schedules_stamped_in_the_future_are_not_counted_as_lead(gate_and_diagnostics):
    gate, diagnostics = gate_and_diagnostics
    assert gate.accept("s", _header(12.0), (), None, allow_future=True) == 12_000_000_000
    assert not any(key.startswith("latency/clock_lead") for key in diagnostics.snapshot())
