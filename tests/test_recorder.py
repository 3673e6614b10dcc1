"""The recorder node and `selftrig record`/`echo` as real subprocesses against an in-process graph."""

import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from rosutil import REPO, executable, private_context, ros_env, wait_for

DOMAIN_ID = 43
MESSAGES_PER_TOPIC = 400
RECORDED = {  # topic -> (message class path, field setter, field getter of the decoded bag message)
    "robot/pose": ("geometry_msgs.msg.PoseStamped",
                   lambda m, v: setattr(m.pose.position, "x", v), lambda d: d.pose.position.x),
    "cmd_vel": ("geometry_msgs.msg.TwistStamped",
                lambda m, v: setattr(m.twist.linear, "x", v), lambda d: d.twist.linear.x),
    "selftrig/measurement": ("geometry_msgs.msg.Vector3Stamped",
                             lambda m, v: setattr(m.vector, "z", v), lambda d: d.vector.z),
}
SELFTRIG = Path(REPO / ".venv" / "bin" / "selftrig")

pytestmark = pytest.mark.graph


@pytest.fixture
def graph():
    """(node, executor, spin_once) in a private context on DOMAIN_ID; /diagnostics collected."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    with private_context(DOMAIN_ID) as context:
        node = rclpy.create_node("recorder_test", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        node.diagnostics = []
        node.create_subscription(DiagnosticArray, "/diagnostics", node.diagnostics.append, 50)
        try:
            yield node, executor, lambda: executor.spin_once(timeout_sec=0.05)
        finally:
            executor.shutdown()
            node.destroy_node()


def start(command, tmp_path):
    log = open(tmp_path / "process.log", "w+")
    process = subprocess.Popen([str(c) for c in command], env=ros_env(DOMAIN_ID), stdout=log,
                               stderr=subprocess.STDOUT)
    return process, log


def recorder_counts(diagnostics) -> dict[str, int]:
    """Latest per-topic message counts reported by the recorder on /diagnostics."""
    counts = {}
    for array in diagnostics:
        for status in array.status:
            if status.name == "/recorder":  # nodes.diagnostics keys: received/<topic without the leading slash>
                counts = {"/" + kv.key.split("/", 1)[1]: int(kv.value) for kv in status.values
                          if kv.key.startswith("received/")}
    return counts


def launch(kind, bag):
    topics = list(RECORDED) + ["/diagnostics"]
    if kind == "node":
        return [executable("recorder"), "--ros-args", "-p", f"bag_path:={bag}", "-p", "use_sim_time:=false",
                "-p", f"topics:=[{','.join(topics)}]"]
    return [SELFTRIG, "record", bag, *topics]


@pytest.mark.parametrize(("kind", "stop_signal"),
                         [("node", signal.SIGINT), ("node", signal.SIGTERM), ("cli", signal.SIGINT)])
def test_recorder_writes_every_message_and_exits_cleanly(graph, tmp_path, kind, stop_signal):
    from selftrig_ros.bagio import bag_topics, read_bag
    from selftrig_ros.topics import message_class

    node, _, spin_once = graph
    bag = tmp_path / "bag"
    process, log = start(launch(kind, bag), tmp_path)
    try:
        publishers = {topic: node.create_publisher(message_class(path), topic, MESSAGES_PER_TOPIC)
                      for topic, (path, _, _) in RECORDED.items()}
        wait_for(lambda: all(p.get_subscription_count() >= 1 for p in publishers.values()), 30,
                 step=spin_once, what="the recorder's subscriptions")
        for index in range(MESSAGES_PER_TOPIC):
            for topic, (_, setter, _) in RECORDED.items():
                message = publishers[topic].msg_type()
                setter(message, float(index))
                publishers[topic].publish(message)
        expected = {"/" + topic: MESSAGES_PER_TOPIC for topic in RECORDED}
        wait_for(lambda: {t: c for t, c in recorder_counts(node.diagnostics).items() if t in expected} == expected,
                 30, step=spin_once, what="the recorder to report every message on /diagnostics")
        process.send_signal(stop_signal)
        assert process.wait(timeout=30) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    log.seek(0)
    output = log.read()
    assert "Traceback" not in output, output

    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["version"] == 9 and metadata["storage_identifier"] == "mcap"
    assert bag_topics(bag)["/robot/pose"] == "geometry_msgs/msg/PoseStamped"
    decoded = {}
    for item in read_bag(bag, topics=list(expected)):
        decoded.setdefault(item.topic, []).append(item.message)
    for topic, (_, _, getter) in RECORDED.items():
        assert [getter(m) for m in decoded["/" + topic]] == [float(i) for i in range(MESSAGES_PER_TOPIC)]


def test_recorder_refuses_to_overwrite_an_existing_bag(tmp_path):
    bag = tmp_path / "existing"
    bag.mkdir()
    process, log = start([executable("recorder"), "--ros-args", "-p", f"bag_path:={bag}"], tmp_path)
    assert process.wait(timeout=30) != 0
    log.seek(0)
    output = log.read()
    assert str(bag) in output and "refusing to overwrite" in output
    assert list(bag.iterdir()) == []


@pytest.mark.parametrize("arguments", [[], ["-p", "bag_path:=''"]])
def test_recorder_rejects_an_empty_bag_path_with_the_reason(tmp_path, arguments):
    process, log = start([executable("recorder"), "--ros-args", *arguments], tmp_path)
    assert process.wait(timeout=30) == 1
    log.seek(0)
    assert "bag_path is required" in log.read()


def test_recorder_rejects_an_unknown_topic_naming_it(tmp_path):
    process, log = start([executable("recorder"), "--ros-args", "-p", f"bag_path:={tmp_path / 'b'}",
                          "-p", "topics:=[robot/pose,no_such_topic]"], tmp_path)
    assert process.wait(timeout=30) == 1
    log.seek(0)
    assert "'no_such_topic'" in log.read()
    assert not (tmp_path / "b").exists()


def test_echo_once_prints_one_yaml_message(graph, tmp_path):
    from geometry_msgs.msg import PoseStamped

    node, _, spin_once = graph
    publisher = node.create_publisher(PoseStamped, "robot/pose", 10)
    process, log = start([SELFTRIG, "echo", "robot/pose", "--once", "--timeout", "30"], tmp_path)
    message = PoseStamped()
    message.header.frame_id = "odom"
    message.pose.position.x = 1.25

    def published_until_exit():
        publisher.publish(message)
        return process.poll() is not None

    try:
        wait_for(published_until_exit, 40, step=spin_once, what="selftrig echo --once to exit")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0
    log.seek(0)
    output = log.read()
    documents = output.split("---\n")
    assert len(documents) == 2 and documents[1] == "", output
    echoed = yaml.safe_load(documents[0])
    assert echoed["header"]["frame_id"] == "odom"
    assert echoed["pose"]["position"] == {"x": 1.25, "y": 0.0, "z": 0.0}
    assert echoed["pose"]["orientation"]["w"] == 1.0


def test_echo_without_publisher_times_out_with_an_error(tmp_path):
    process, log = start([SELFTRIG, "echo", "cmd_vel", "--timeout", "1"], tmp_path)
    assert process.wait(timeout=30) == 2
    log.seek(0)
    assert "no message on 'cmd_vel' within 1 s" in log.read()


def test_recorder_rejects_a_type_it_cannot_describe_before_creating_the_bag(tmp_path):
    bag = tmp_path / "b"
    process, log = start([executable("recorder"), "--ros-args", "-p", f"bag_path:={bag}",
                          "-p", "topics:=[odd=nonexistent_msgs/msg/Thing]"], tmp_path)
    assert process.wait(timeout=30) == 1
    log.seek(0)
    assert "nonexistent_msgs/msg/Thing" in log.read()
    assert not bag.exists()
