"""The readiness handshake's decisions (nodes.readiness), without DDS: declarations, match counts,
the coordinator's go condition."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # noqa: E402

from selftrig_ros.nodes.readiness import (GO, Declaration, missing_matches,  # noqa: E402
                                          missing_participants)


def _declaration(name: str, publishes=(), subscribes=(), ready=True, ready_for=(), state="") -> Declaration:
    return Declaration(name=name, publishes=frozenset(publishes), subscribes=frozenset(subscribes), ready=ready,
                       ready_for=frozenset(ready_for), message="ready" if ready else "waiting", state=state)


def test_a_declaration_survives_its_message():
    declaration = _declaration("/robot1/plant_sim", ["/clock", "/robot1/robot/pose"], ["/robot1/cmd_vel"],
                               ready=False, ready_for=["/robot1/plant_sim", "/robot1/particle_filter"], state=GO)
    assert Declaration.from_message(declaration.to_message()) == declaration
    assert declaration.to_message().level == DiagnosticStatus.WARN


@pytest.mark.parametrize("name, values, reason", [
    ("plant_sim", {"publishes": "", "subscribes": "", "ready_for": ""}, "not a fully qualified node name"),
    ("/plant_sim", {"publishes": "", "ready_for": ""}, "lacks subscribes"),
    ("/plant_sim", {"publishes": "", "subscribes": "", "ready_for": "", "state": "paused"}, "state 'paused'"),
])
def test_a_malformed_declaration_is_refused_with_the_reason(name, values, reason):
    msg = DiagnosticStatus(name=name, values=[KeyValue(key=k, value=v) for k, v in values.items()])
    with pytest.raises(ValueError, match=reason):
        Declaration.from_message(msg)


def test_a_writer_waits_for_one_matched_reader_per_declared_reader_and_for_the_graph():
    declarations = [_declaration("/filter", subscribes=["/measurement"]),
                    _declaration("/recorder", subscribes=["/measurement", "/cmd_vel"])]
    # Two declared readers of /measurement: one match is not enough, whatever the graph shows.
    assert missing_matches(declarations, [("/measurement", 1, 1)], []) == ["/measurement: 1 of 2 readers matched"]
    assert missing_matches(declarations, [("/measurement", 2, 2)], []) == []
    # A reader the graph shows but nobody declared (ros2 topic echo) is waited for as well.
    assert missing_matches(declarations, [("/measurement", 2, 3)], []) == ["/measurement: 2 of 3 readers matched"]
    # Nobody reads /tau: nothing to wait for.
    assert missing_matches(declarations, [("/tau", 0, 0)], []) == []


def test_a_reader_waits_for_one_matched_writer_per_declared_writer():
    declarations = [_declaration("/controller", publishes=["/cmd_vel"]),
                    _declaration("/injector", publishes=["/cmd_vel"])]
    assert missing_matches(declarations, [], [("/cmd_vel", 1, 2)]) == ["/cmd_vel: 1 of 2 writers matched"]
    assert missing_matches(declarations, [], [("/cmd_vel", 2, 2)]) == []


def test_the_coordinator_says_go_only_when_everyone_is_ready_for_everyone():
    everyone = ["/plant_sim", "/particle_filter", "/trigger_controller"]
    declarations = {"/plant_sim": _declaration("/plant_sim", ready_for=everyone),
                    "/particle_filter": _declaration("/particle_filter", ready_for=everyone)}
    participants = ["/particle_filter", "/trigger_controller"]
    assert missing_participants(declarations, "/plant_sim", participants) == ["/trigger_controller: not declared"]
    declarations["/trigger_controller"] = _declaration("/trigger_controller", ready=False)
    assert missing_participants(declarations, "/plant_sim", participants) == ["/trigger_controller: waiting"]
    # Ready, but before it knew of the filter: its filter-facing endpoints were not counted.
    declarations["/trigger_controller"] = _declaration("/trigger_controller",
                                                       ready_for=["/plant_sim", "/trigger_controller"])
    assert missing_participants(declarations, "/plant_sim", participants) == [
        "/trigger_controller: not yet ready for /particle_filter"]
    declarations["/trigger_controller"] = _declaration("/trigger_controller", ready_for=everyone)
    assert missing_participants(declarations, "/plant_sim", participants) == []
