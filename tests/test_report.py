"""``selftrig report`` on a synthetic bag written with rosbags from known trajectories."""

import json

import numpy as np
import pytest

from selftrig_ros.bagio import BagWriter
from selftrig_ros.cli import main as selftrig
from selftrig_ros.core.config import CostParams
from selftrig_ros.core.dynamics.model import advance_pose, tracking_error
from selftrig_ros.core.evaluation.realized_cost import hold_last, realized_cost

REFERENCE_TWIST = np.array([1.0, 0.5])
ROBOT_TWIST = np.array([0.9, 0.45])
ROBOT_START = np.array([-0.4, 0.3, 0.2])
ROBOT_T = np.arange(0.0, 5.0 + 1e-9, 0.01)
# Reference poses at another rate and phase: the report must advance them along their arc.
REFERENCE_T = np.arange(0.0, 5.0 + 1e-9, 0.02) + 0.004
TRANSMISSIONS = np.array([0.05, 0.4, 0.9, 1.7, 2.2, 3.4, 4.1])
COMMANDS = np.array([[1.2, 0.3], [0.8, 0.6], [1.0, 0.5], [0.7, 0.2], [1.1, 0.4], [0.9, 0.55], [1.0, 0.5]])
TAU_MAX = np.full(TRANSMISSIONS.size, 1.5)


def exact_pose(start, twist, t):
    t = np.asarray(t)
    return advance_pose(np.tile(start, (t.size, 1)), np.tile(twist, (t.size, 1)), t)


def write_bag(path):
    with BagWriter(path) as writer:
        types = writer.message_types()

        def header(t):
            sec = int(np.floor(t))
            return types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9))),
                frame_id="world")

        def pose_msg(t, pose):
            q = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(pose[2] / 2), w=np.cos(pose[2] / 2))
            point = types["geometry_msgs/msg/Point"](x=pose[0], y=pose[1], z=0.0)
            return types["geometry_msgs/msg/PoseStamped"](
                header=header(t), pose=types["geometry_msgs/msg/Pose"](position=point, orientation=q))

        def vector(x, y=0.0, z=0.0):
            return types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

        def twist_msg(t, v, w):
            return types["geometry_msgs/msg/TwistStamped"](
                header=header(t), twist=types["geometry_msgs/msg/Twist"](linear=vector(v), angular=vector(0, 0, w)))

        def vector_msg(t, x, y=0.0, z=0.0):
            return types["geometry_msgs/msg/Vector3Stamped"](header=header(t), vector=vector(x, y, z))

        series = {
            "/robot/pose": [(t, pose_msg(t, p)) for t, p in zip(ROBOT_T, exact_pose(ROBOT_START, ROBOT_TWIST, ROBOT_T))],
            "/reference/pose": [(t, pose_msg(t, p)) for t, p in
                                zip(REFERENCE_T, exact_pose(np.zeros(3), REFERENCE_TWIST, REFERENCE_T))],
            "/reference/twist": [(t, twist_msg(t, *REFERENCE_TWIST)) for t in REFERENCE_T],
            "/cmd_vel": [(t, twist_msg(t, *u)) for t, u in zip(TRANSMISSIONS, COMMANDS)],
            "/selftrig/measurement": [(t, vector_msg(t, 0.1, 0.2, 0.3)) for t in TRANSMISSIONS],
            "/selftrig/tau": [(t, vector_msg(t, 0.5, m, 0.01)) for t, m in zip(TRANSMISSIONS, TAU_MAX)],
        }
        type_of = {"/robot/pose": "geometry_msgs/msg/PoseStamped", "/reference/pose": "geometry_msgs/msg/PoseStamped",
                   "/reference/twist": "geometry_msgs/msg/TwistStamped", "/cmd_vel": "geometry_msgs/msg/TwistStamped",
                   "/selftrig/measurement": "geometry_msgs/msg/Vector3Stamped",
                   "/selftrig/tau": "geometry_msgs/msg/Vector3Stamped"}
        for topic, type_name in type_of.items():
            writer.add_topic(topic, type_name)
        events = sorted((t, topic, msg) for topic, items in series.items() for t, msg in items)
        for t, topic, msg in events:
            writer.write(topic, int(round(t * 1e9)), writer.serialize(msg, type_of[topic]))


def expected_cost(cost):
    robot = exact_pose(ROBOT_START, ROBOT_TWIST, ROBOT_T)
    reference = exact_pose(np.zeros(3), REFERENCE_TWIST, ROBOT_T)
    # The report starts where both poses exist: the first robot stamp at or after REFERENCE_T[0].
    keep = ROBOT_T >= REFERENCE_T[0]
    times = ROBOT_T[keep]
    errors = tracking_error(robot[keep], reference[keep])
    inputs = hold_last(TRANSMISSIONS, COMMANDS, times, [0.0, 0.0])
    return realized_cost(times, errors, inputs, TRANSMISSIONS, cost)


def test_report_matches_realized_cost_computed_from_the_known_trajectories(tmp_path, capsys):
    bag = tmp_path / "run"
    write_bag(bag)
    out_json, out_png = tmp_path / "report.json", tmp_path / "fig.png"
    assert selftrig(["report", str(bag), "--json", str(out_json), "--plot", str(out_png)]) == 0
    report = json.loads(out_json.read_text())
    expected = expected_cost(CostParams())
    assert report["discounted_cost"] == pytest.approx(expected.discounted_cost, rel=1e-9)
    assert report["tracking_cost"] == pytest.approx(expected.tracking_cost, rel=1e-9)
    assert report["transmissions"] == TRANSMISSIONS.size
    assert report["tau_max"] == pytest.approx(np.diff(TRANSMISSIONS).max(), abs=1e-9)
    assert report["tau_median"] == pytest.approx(np.median(np.diff(TRANSMISSIONS)), abs=1e-9)
    assert report["max_error_norm"] == pytest.approx(expected.max_error_norm, rel=1e-9)
    assert report["transmissions_outside_window"] == 0
    assert report["segment_switches"] == []  # constant reference twist
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "discounted_cost" in capsys.readouterr().out


def test_report_uses_cost_overrides(tmp_path):
    bag = tmp_path / "run"
    write_bag(bag)
    cost_file, out_json = tmp_path / "cost.json", tmp_path / "r.json"
    cost_file.write_text(json.dumps({"sampling_cost": 2.0, "gamma": 0.9}))
    assert selftrig(["report", str(bag), "--cost-json", str(cost_file), "--json", str(out_json)]) == 0
    expected = expected_cost(CostParams(sampling_cost=2.0, gamma=0.9))
    assert json.loads(out_json.read_text())["discounted_cost"] == pytest.approx(expected.discounted_cost, rel=1e-9)


def test_report_names_a_missing_topic(tmp_path, capsys):
    bag = tmp_path / "empty"
    with BagWriter(bag) as writer:
        writer.add_topic("/cmd_vel", "geometry_msgs/msg/TwistStamped")
    assert selftrig(["report", str(bag)]) == 2
    assert "/robot/pose" in capsys.readouterr().err


def test_report_of_a_missing_bag_is_a_user_error(tmp_path, capsys):
    assert selftrig(["report", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
