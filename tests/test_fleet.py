"""A fleet as processes: one plant_sim simulating robot1 ... robotN on one /clock, three nodes per
robot, the nodes of one kind hosted by one process (launcher.plan_graph).

The single robot is the fleet of one (no second code path), and lockstep makes a fleet run as
deterministic as a single one: robot k of a fleet draws the noise streams it would draw alone
(nodes.plant_sim), so robot1 of a three-robot fleet transmits at the same instants as the single
robot and sees the same true errors (to rounding: the plant moves every robot on exact arcs, cut
at every event of any robot); every robot's streams are complete in the bag.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rosutil import executable  # noqa: E402
from selftrig_ros.bag_series import read_series  # noqa: E402
from selftrig_ros.bagio import read_bag  # noqa: E402
from selftrig_ros.core.errors import BagFileError  # noqa: E402
from selftrig_ros.launcher import GRAPH_NODES, run_graph, run_overrides  # noqa: E402
from selftrig_ros.nodes.messages import stamp_ns  # noqa: E402
from selftrig_ros.streams import check_streams  # noqa: E402
from selftrig_ros.topics import TRUE_ERROR  # noqa: E402

pytestmark = pytest.mark.graph

SINGLE_DOMAIN, FLEET_DOMAIN = 144, 145
DURATION = 6.0
ROBOTS = 3


def _true_errors(bag, namespace: str) -> list[tuple[int, float, float, float]]:
    topic = f"{namespace}/{TRUE_ERROR}"
    return [(stamp_ns(m.message.header.stamp), m.message.vector.x, m.message.vector.y, m.message.vector.z)
            for m in read_bag(bag, topics=[topic])]


def _run(tmp_path, name: str, domain_id: int, robots: int):
    bag = tmp_path / f"{name}_bag"
    overrides = run_overrides(duration=DURATION, real_time_factor=4.0, policy="adp", record=str(bag))
    result = run_graph(domain_id=domain_id, log_dir=tmp_path / name, timeout=240.0, overrides=overrides,
                       nodes=("recorder",) + GRAPH_NODES, robots=robots)
    assert result.ok, (result.problems, result.returncodes)
    return bag, result


def test_a_fleet_runs_every_robot_completely_and_robot1_as_if_alone(tmp_path):
    for name in GRAPH_NODES + ("recorder",):
        executable(name)
    single_bag, _ = _run(tmp_path, "single", SINGLE_DOMAIN, 1)
    fleet_bag, fleet = _run(tmp_path, "fleet", FLEET_DOMAIN, ROBOTS)
    assert len(fleet.returncodes) == 2 + 3  # one plant, one recorder, one process per kind of robot node

    alone = _true_errors(single_bag, "")
    assert len(alone) >= 5
    per_robot = {}
    for k in range(1, ROBOTS + 1):
        namespace = f"/robot{k}"
        check = check_streams(fleet_bag, duration=DURATION, namespace=namespace)
        assert check.complete and not check.unscheduled, f"{namespace}:\n{check.describe()}"
        per_robot[k] = _true_errors(fleet_bag, namespace)
    assert [row[0] for row in per_robot[1]] == [row[0] for row in alone], "robot1 transmits at other instants"
    np.testing.assert_allclose(np.array(per_robot[1])[:, 1:], np.array(alone)[:, 1:], rtol=0, atol=1e-9,
                               err_msg="robot1 of the fleet sees other errors than the robot alone")
    assert per_robot[2] != per_robot[1] and per_robot[3] != per_robot[2], "the robots share one noise stream"
    topics = {m.topic for m in read_bag(fleet_bag, topics=["/clock", "/robot2/robot/pose", "/robot/pose"])}
    assert topics == {"/clock", "/robot2/robot/pose"}, "one /clock for the fleet, robot topics in namespaces"
    # selftrig report's series, per robot of the fleet bag; without a namespace the bag is ambiguous.
    assert read_series(fleet_bag, "/robot2").measurement_t.size == len(per_robot[2])
    with pytest.raises(BagFileError, match="several topics"):
        read_series(fleet_bag)
