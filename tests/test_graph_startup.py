"""Start-up cannot race: the graph and the recorder started in every rotation of their order, each
node after a random delay of 0-3 s; the bag holds every sample of every stream from t = 0 and
every transmission after the first is one the controller scheduled (nodes.readiness)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rosutil import executable  # noqa: E402
from selftrig_ros.launcher import GRAPH_NODES, run_graph  # noqa: E402
from selftrig_ros.streams import check_streams  # noqa: E402

pytestmark = pytest.mark.graph

NODES = ("recorder",) + GRAPH_NODES
DOMAINS = itertools.count(120)
DURATION = 4.0


@pytest.mark.parametrize("rotation", range(len(NODES)))
def test_every_start_order_and_delay_gives_complete_streams(tmp_path, rotation):
    for name in NODES:
        executable(name)
    order = NODES[rotation:] + NODES[:rotation]  # each node first once and last once
    offsets = np.sort(np.random.default_rng(rotation).uniform(0.0, 3.0, len(order)))
    delays = dict(zip(order, offsets.tolist()))
    bag = tmp_path / "bag"
    overrides = {"plant_sim": {"duration": DURATION, "real_time_factor": 5.0},
                 "trigger_controller": {"policy": "tau_max", "problem_set": "tau_max=mati"},
                 "recorder": {"bag_path": str(bag), "use_sim_time": True}}
    result = run_graph(domain_id=next(DOMAINS), log_dir=tmp_path / "logs", timeout=90.0, overrides=overrides,
                       nodes=NODES, delays=delays)
    logs = "\n".join(f"--- {name}\n{(tmp_path / 'logs' / f'{name}.log').read_text(errors='replace')[-2000:]}"
                     for name in NODES)
    assert result.ok, f"{result.problems} {result.returncodes} (delays {delays})\n{logs}"
    check = check_streams(bag, duration=DURATION)
    assert check.transmissions[0] == 0 and len(check.transmissions) >= DURATION / 1.3
    assert check.complete and not check.unscheduled, f"delays {delays}\n{check.describe()}"


def _without(bag, out, dropped: set[tuple[str, int]]):
    """Copy ``bag`` without the samples (relative topic, stamp [ns]) in ``dropped``."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from selftrig_ros.bagio import BagWriter, bag_topics, mcap_file

    with BagWriter(out) as writer, mcap_file(bag).open("rb") as stream:
        for topic, type_name in bag_topics(bag).items():
            writer.add_topic(topic, type_name)
        for _schema, channel, message, decoded in make_reader(
                stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            header = decoded if hasattr(decoded, "stamp") else getattr(decoded, "header", None)
            stamp = None if header is None else header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
            if (channel.topic.lstrip("/"), stamp) not in dropped:
                writer.write(channel.topic, message.log_time, message.data)
    return out


def _recorded_run(tmp_path, *, duration: float):
    """A recorded tau_max run of ``duration`` sim seconds at 5x; the bag's path."""
    for name in NODES:
        executable(name)
    bag = tmp_path / "bag"
    overrides = {"plant_sim": {"duration": duration, "real_time_factor": 5.0},
                 "trigger_controller": {"policy": "tau_max", "problem_set": "tau_max=mati"},
                 "recorder": {"bag_path": str(bag), "use_sim_time": True}}
    result = run_graph(domain_id=next(DOMAINS), log_dir=tmp_path / "logs", timeout=90.0, overrides=overrides,
                       nodes=NODES)
    assert result.ok, result.problems
    return bag


def test_the_stream_check_finds_a_dropped_sample(tmp_path):
    """The check above can fail: a recorded run minus one reference sample, one command and one
    schedule is reported with exactly those stamps."""
    bag = _recorded_run(tmp_path, duration=2.0)
    check = check_streams(bag, duration=2.0)
    assert check.complete and not check.unscheduled, check.describe()
    first, second = check.transmissions[:2]
    dropped = {("reference/pose", 1_000_000_000), ("cmd_vel", first), ("selftrig/next_transmission", second)}
    damaged = check_streams(_without(bag, tmp_path / "damaged", dropped), duration=2.0)
    assert damaged.reports["reference/pose"].missing == (1_000_000_000,)
    assert damaged.reports["reference/twist"].complete
    assert damaged.reports["cmd_vel"].missing == (first,)
    assert damaged.reports["selftrig/next_transmission"].missing == (second,)
    assert damaged.unscheduled == (second,)


def test_viewers_get_odometry_and_trails_in_consistent_frames(tmp_path):
    """robot/odom and reference/odom every 5th pose sample (frame odom, child the body frame, the
    pose of the ground-truth sample at the same stamp), and their trails as nav_msgs/Path."""
    from selftrig_ros.bagio import bag_topics, read_bag

    bag = _recorded_run(tmp_path, duration=2.0)
    types = bag_topics(bag)
    messages: dict[str, list] = {}
    for entry in read_bag(bag):
        messages.setdefault(entry.topic, []).append(entry.message)
    for prefix, child in (("robot", "base_link"), ("reference", "reference_link")):
        assert types[f"/{prefix}/odom"] == "nav_msgs/msg/Odometry" and types[f"/{prefix}/path"] == "nav_msgs/msg/Path"
        poses = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m.pose for m in messages[f"/{prefix}/pose"]}
        odoms = messages[f"/{prefix}/odom"]
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in odoms]
        assert stamps == list(range(0, 2_000_000_001, 100_000_000)), stamps  # every 5th sample of 50 Hz
        for odom, stamp in zip(odoms, stamps):
            assert (odom.header.frame_id, odom.child_frame_id) == ("odom", child)
            assert odom.pose.pose.position.x == poses[stamp].position.x
            assert odom.pose.pose.orientation.z == poses[stamp].orientation.z
        paths = messages[f"/{prefix}/path"]
        assert [len(p.poses) for p in paths] == [1, 11, 21]  # every 10th odometry, the trail so far
        assert all(p.header.frame_id == "odom" for p in paths)
        assert [q.pose.position.x for q in paths[-1].poses] == [o.pose.pose.position.x for o in odoms]
