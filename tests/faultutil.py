"""Shared machinery of the fault-injection tests: malformed messages, result files and figures.

Fast tests (``make test``) write their reduced figures to ``build/faults/``; the long campaign
(``make faults`` = ``pytest -m faults_long``) writes ``benchmarks/faults/{malformed, lossy_link,
process_faults, recorder_load}.png`` and merges its numbers into ``benchmarks/faults/results.json``
(one top-level key per campaign, so campaigns can be re-run one at a time).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Callable

from rosutil import REPO

FAST_DIR = REPO / "build" / "faults"
CAMPAIGN_DIR = REPO / "benchmarks" / "faults"

# ------------------------------------------------------------------ malformed messages

#: Injected defect -> reject reason the MessageGate must report.
KINDS = {
    "nan": "non_finite",
    "inf": "non_finite",
    "huge": "out_of_range",
    "wrong_frame": "wrong_frame",
    "future_stamp": "future_stamp",
    "stale_stamp": "stale_stamp",
    "out_of_order": "out_of_order",
}
HUGE = 1e300
FUTURE_S = 10.0   # ahead of the node clock (max_future: 1 s in the receivers, 0.05 s in the plant)
STALE_S = 6.0     # behind the node clock (max_age is 5 s)
BACKWARDS_S = 0.5  # earlier than the last accepted stamp on the topic, within max_age


def _header(msg):
    from std_msgs.msg import Header

    return msg if isinstance(msg, Header) else msg.header


def set_float(msg, value: float) -> None:
    """Put ``value`` into the first float the receiving node uses (x of the payload)."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped, Vector3Stamped

    if isinstance(msg, TwistStamped):
        msg.twist.linear.x = value
    elif isinstance(msg, Vector3Stamped):
        msg.vector.x = value
    elif isinstance(msg, PoseStamped):
        msg.pose.position.x = value
    elif isinstance(msg, PoseWithCovarianceStamped):
        msg.pose.pose.position.x = value
    else:
        raise TypeError(f"{type(msg).__name__} carries no float")


def valid_message(topic: str, stamp_ns: int):
    """A well-formed message of contract topic ``topic`` stamped ``stamp_ns`` (documented frame)."""
    from selftrig_ros.nodes.messages import REFERENCE_FRAME, ROBOT_FRAME, WORLD_FRAME, contract_class, to_stamp

    frames = {"cmd_vel": ROBOT_FRAME, "selftrig/measurement": ROBOT_FRAME, "selftrig/estimate": ROBOT_FRAME,
              "selftrig/transmission_lost": ROBOT_FRAME, "selftrig/reference_measurement": REFERENCE_FRAME,
              "reference/twist": REFERENCE_FRAME, "reference/pose": WORLD_FRAME, "robot/pose": WORLD_FRAME,
              "selftrig/next_transmission": ""}
    msg = contract_class(topic)()
    header = _header(msg)
    header.stamp, header.frame_id = to_stamp(stamp_ns), frames[topic]
    if hasattr(msg, "pose"):
        pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
        pose.orientation.w = 1.0
    if hasattr(msg, "twist"):
        msg.twist.linear.x = 1.0
    return msg


def carries_floats(topic: str) -> bool:
    from std_msgs.msg import Header

    from selftrig_ros.nodes.messages import contract_class

    return contract_class(topic) is not Header


def kinds_for(topic: str, *, frame_checked: bool = True, future_checked: bool = True) -> list[str]:
    """The defects that apply to ``topic`` (no float defects for Header-only topics)."""
    kinds = ["nan", "inf", "huge"] if carries_floats(topic) else []
    if frame_checked:
        kinds.append("wrong_frame")
    if future_checked:
        kinds.append("future_stamp")
    return kinds + ["stale_stamp", "out_of_order"]


def malformed_message(topic: str, kind: str, now_ns: int, last_ns: int):
    """A message of ``topic`` with defect ``kind`` judged against clock ``now_ns``.

    ``last_ns`` is the stamp of the last valid message the node accepted on ``topic`` (the
    ``out_of_order`` defect is earlier than it, and valid otherwise).
    """
    from selftrig_ros.nodes.messages import NS_PER_S

    stamps = {"future_stamp": now_ns + round(FUTURE_S * NS_PER_S), "stale_stamp": now_ns - round(STALE_S * NS_PER_S),
              "out_of_order": last_ns - round(BACKWARDS_S * NS_PER_S)}
    msg = valid_message(topic, stamps.get(kind, now_ns))
    if kind in ("nan", "inf", "huge"):
        set_float(msg, {"nan": math.nan, "inf": math.inf, "huge": HUGE}[kind])
    elif kind == "wrong_frame":
        _header(msg).frame_id = "map"
    return msg


def rejected_total(counters: dict[str, int], topic: str) -> int:
    prefix = f"rejected/{topic}/"
    return sum(v for k, v in counters.items() if k.startswith(prefix))


# ------------------------------------------------------------------ results and figures


def write_results(directory: Path, campaign: str, results: dict) -> Path:
    """Merge ``results`` under key ``campaign`` into ``directory``/results.json; return the path."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "results.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    data[campaign] = results
    temporary = path.with_suffix(f".{os.getpid()}.tmp")
    temporary.write_text(json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")
    os.replace(temporary, path)
    return path


def figure(path: Path, draw: Callable, *, ncols: int = 1, width: float = 7.0, height: float = 4.0) -> Path:
    """Draw with ``draw(axes)`` on a matplotlib Agg figure and save it to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    draw(axes[0] if ncols > 1 else axes[0][0])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def malformed_figure(path: Path, rows: list[dict], title: str) -> Path:
    """Bars of injected / rejected / crashes per (node, topic); ``rows`` from the malformed tests."""
    import numpy as np

    groups: dict[str, dict[str, int]] = {}
    for row in rows:
        group = groups.setdefault(f"{row['node']}\n{row['topic']}", {"injected": 0, "rejected": 0, "crashes": 0})
        for key in group:
            group[key] += row[key]

    def draw(ax):
        labels = list(groups)
        x = np.arange(len(labels))
        for offset, key, color in ((-0.27, "injected", "tab:blue"), (0.0, "rejected", "tab:green"),
                                   (0.27, "crashes", "tab:red")):
            ax.bar(x + offset, [groups[label][key] for label in labels], 0.27, label=key, color=color)
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel("messages")
        ax.set_title(title, fontsize=9)
        ax.legend()

    return figure(path, draw, width=max(7.0, 0.9 * len(groups)))


# ------------------------------------------------------------------ graph runs with a bag

#: The controller of the fault campaigns: tau_max policy on the explicit MATI bound (needs no
#: model file, so every campaign measures the loop, not the network).
CONTROLLER = {"policy": "tau_max", "problem_set": "tau_max=mati"}


def run_recorded_graph(domain_id: int, workdir: Path, *, plant: dict | None = None,
                       controller: dict | None = None, duration: float = 12.0, rate: float = 20.0,
                       timeout: float = 120.0):
    """One recorded run of the whole graph (recorder first; the plant waits for it at t = 0).

    Returns (GraphResult, bag path, {node: log tail}).
    """
    from selftrig_ros.launcher import GRAPH_NODES, run_graph

    bag = workdir / "bag"
    overrides = {"plant_sim": {"duration": duration, "real_time_factor": rate, **(plant or {})},
                 "trigger_controller": dict(controller or CONTROLLER),
                 "recorder": {"bag_path": str(bag), "use_sim_time": True}}
    result = run_graph(domain_id=domain_id, log_dir=workdir / "logs", timeout=timeout, overrides=overrides,
                       nodes=("recorder",) + GRAPH_NODES)
    logs = {name: (workdir / "logs" / f"{name}.log").read_text(errors="replace")[-3000:]
            for name in ("recorder",) + GRAPH_NODES if (workdir / "logs" / f"{name}.log").exists()}
    return result, bag, logs


def bag_metrics(bag: Path) -> dict:
    """Realized cost and error statistics of a recorded run (what ``selftrig report`` computes)."""
    import numpy as np

    from selftrig_ros.bagio import read_bag
    from selftrig_ros.bag_series import read_series, tracking_errors
    from selftrig_ros.core.config import CostParams
    from selftrig_ros.core.evaluation.realized_cost import hold_last, realized_cost

    series = read_series(bag)
    times, errors = tracking_errors(series)
    inputs = hold_last(series.cmd_t, series.cmd, times, [0.0, 0.0])
    inside = (series.measurement_t >= times[0]) & (series.measurement_t <= times[-1])
    cost = realized_cost(times, errors, inputs, series.measurement_t[inside], CostParams())
    distance = np.hypot(errors[:, 0], errors[:, 1])
    lost = sum(1 for item in read_bag(bag, topics=["/selftrig/transmission_lost"]))
    return {"discounted_cost": cost.discounted_cost, "tracking_cost": cost.tracking_cost,
            "sampling_cost": cost.sampling_cost, "received": int(series.measurement_t.size), "lost": lost,
            "max_error_m": float(distance.max()), "late_max_error_m": float(distance[times > times[-1] - 1.5].max()),
            "finite": bool(np.isfinite(errors).all() and np.isfinite(cost.discounted_cost)),
            "end_time_s": float(times[-1])}


def lossy_figure(path: Path, rows: list[dict], title: str) -> Path:
    """Tracking cost and max error per drop rate (mean and worst over the runs of each rate)."""
    import numpy as np

    drops = sorted({row["drop"] for row in rows})

    def stats(key):
        values = [[row[key] for row in rows if row["drop"] == d] for d in drops]
        return np.array([np.mean(v) for v in values]), np.array([np.max(v) for v in values])

    def draw(axes):
        for ax, key, label in ((axes[0], "tracking_cost", "discounted tracking cost"),
                               (axes[1], "max_error_m", "max tracking error [m]")):
            mean, worst = stats(key)
            x = np.arange(len(drops))
            ax.bar(x - 0.2, mean, 0.4, label="mean")
            ax.bar(x + 0.2, worst, 0.4, label="worst run")
            ax.axhline(mean[0], color="k", lw=0.8, ls="--", label="loss-free mean")
            ax.set_xticks(x, [f"{d:.0%}" for d in drops])
            ax.set_xlabel("transmission drop probability")
            ax.set_ylabel(label)
            ax.legend(fontsize=8)
        axes[0].set_title(title, fontsize=9)

    return figure(path, draw, ncols=2, width=5.5)


def message_key(topic: str, msg) -> tuple:
    """(topic, stamp [ns], frame_id, first float) identifying an injected message in a bag."""
    if not (hasattr(msg, "header") or hasattr(msg, "frame_id")):  # /clock: never injected
        return (topic.lstrip("/"),)
    header = msg.header if hasattr(msg, "header") else msg
    if hasattr(msg, "twist"):  # TwistStamped, or Odometry's TwistWithCovariance
        value = (msg.twist.twist if hasattr(msg.twist, "twist") else msg.twist).linear.x
    elif hasattr(msg, "vector"):
        value = msg.vector.x
    elif hasattr(msg, "pose"):
        value = (msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose).position.x
    else:
        value = None
    return topic.lstrip("/"), header.stamp.sec * 1_000_000_000 + header.stamp.nanosec, header.frame_id, repr(value)


def filtered_bag(bag: Path, out: Path, drop: set) -> Path:
    """Copy ``bag`` to ``out`` without the messages whose :func:`message_key` is in ``drop``."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from selftrig_ros.bagio import BagWriter, bag_topics, mcap_file

    with BagWriter(out) as writer:
        for topic, type_name in bag_topics(bag).items():
            writer.add_topic(topic, type_name)
        with mcap_file(bag).open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, decoded in reader.iter_decoded_messages():
                if message_key(channel.topic, decoded) not in drop:
                    writer.write(channel.topic, message.log_time, message.data)
    return out
