"""The time series of a recorded run, read from a bag: poses, reference, commands, transmissions.

Everything comes from header stamps (sim time), not log times, through the independent MCAP
reader (bagio.read_bag). ``selftrig report`` computes the realized cost from these series; tests
and benchmarks use them the same way.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from selftrig_ros.core.errors import BagFileError


@dataclasses.dataclass(frozen=True)
class BagSeries:
    """Time series extracted from a bag (times in seconds of sim time from header stamps).

    robot_t (K,), robot_pose (K, 3); reference_t (L,), reference_pose (L, 3);
    reference_twist_t (P,), reference_twist (P, 2); cmd_t (C,), cmd (C, 2); measurement_t (M,);
    tau_t (D,), tau_max (D,) from ``selftrig/tau`` (empty when the topic is absent).
    """

    robot_t: np.ndarray
    robot_pose: np.ndarray
    reference_t: np.ndarray
    reference_pose: np.ndarray
    reference_twist_t: np.ndarray
    reference_twist: np.ndarray
    cmd_t: np.ndarray
    cmd: np.ndarray
    measurement_t: np.ndarray
    tau_t: np.ndarray
    tau_max: np.ndarray


def _stamp(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _pose_row(pose) -> tuple[float, float, float]:
    q = pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return pose.position.x, pose.position.y, yaw


def _find_topic(available: dict[str, str], name: str, required: bool, namespace: str | None = None) -> str | None:
    """Bag topic for contract name ``name``: '<namespace>/name' when a namespace is given, else
    '/name' or a unique '/<namespace>/name'."""
    if namespace is not None:
        topic = f"/{namespace.strip('/')}/{name}" if namespace.strip("/") else f"/{name}"
        if topic in available or not required:
            return topic if topic in available else None
        raise BagFileError(f"bag has no topic {topic!r} (it has: {', '.join(sorted(available)) or 'none'})")
    exact = "/" + name.lstrip("/")
    if exact in available:
        return exact
    matches = [topic for topic in available if topic.endswith(exact)]
    if len(matches) > 1:
        raise BagFileError(f"bag holds several topics ending in {exact!r}: {matches}; name the robot's namespace "
                           "(selftrig report --namespace)")
    if not matches and required:
        raise BagFileError(f"bag has no topic {exact!r} (it has: {', '.join(sorted(available)) or 'none'})")
    return matches[0] if matches else None


def read_series(bag: Path | str, namespace: str | None = None) -> BagSeries:
    """Extract the report's time series from ``bag``.

    ``namespace`` selects one robot of a fleet bag (``/robot2``); None takes the topics at the
    root or in the bag's only namespace.

    Raises
    ------
    BagFileError
        When a required topic (robot/pose, reference/pose) is missing or holds fewer than 2 samples.
    """
    from selftrig_ros.bagio import bag_topics, read_bag

    available = bag_topics(bag)
    names = {name: _find_topic(available, name, required=name in ("robot/pose", "reference/pose"), namespace=namespace)
             for name in ("robot/pose", "reference/pose", "reference/twist", "cmd_vel",
                          "selftrig/measurement", "selftrig/tau")}
    rows: dict[str, list] = {name: [] for name in names}
    by_topic = {topic: name for name, topic in names.items() if topic is not None}
    for item in read_bag(bag, topics=list(by_topic)):
        name, msg = by_topic[item.topic], item.message
        if name in ("robot/pose", "reference/pose"):
            rows[name].append((_stamp(msg.header), *_pose_row(msg.pose)))
        elif name in ("reference/twist", "cmd_vel"):
            rows[name].append((_stamp(msg.header), msg.twist.linear.x, msg.twist.angular.z))
        elif name == "selftrig/measurement":
            rows[name].append((_stamp(msg.header),))
        else:
            rows[name].append((_stamp(msg.header), msg.vector.y))

    def table(name: str, width: int) -> np.ndarray:
        array = np.asarray(sorted(rows[name]), dtype=np.float64).reshape(-1, width)
        return array

    robot, reference = table("robot/pose", 4), table("reference/pose", 4)
    for name, array in (("robot/pose", robot), ("reference/pose", reference)):
        if array.shape[0] < 2:
            raise BagFileError(f"bag topic {names[name]!r} holds {array.shape[0]} samples; need at least 2")
    twist, cmd = table("reference/twist", 3), table("cmd_vel", 3)
    measurement, tau = table("selftrig/measurement", 1), table("selftrig/tau", 2)
    return BagSeries(
        robot_t=robot[:, 0], robot_pose=robot[:, 1:], reference_t=reference[:, 0],
        reference_pose=reference[:, 1:], reference_twist_t=twist[:, 0], reference_twist=twist[:, 1:],
        cmd_t=cmd[:, 0], cmd=cmd[:, 1:], measurement_t=measurement[:, 0],
        tau_t=tau[:, 0], tau_max=tau[:, 1],
    )


def tracking_errors(series: BagSeries) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (K',) and tracking errors (K', 3) on the robot stamps covered by a reference pose."""
    from selftrig_ros.core.dynamics.model import advance_pose, tracking_error
    from selftrig_ros.core.evaluation.realized_cost import hold_last

    times = series.robot_t[series.robot_t >= series.reference_t[0]]
    if times.size < 2:
        raise BagFileError("robot/pose and reference/pose overlap in fewer than 2 samples")
    index = np.searchsorted(series.reference_t, times, side="right") - 1
    twist = hold_last(series.reference_twist_t, series.reference_twist, series.reference_t[index], [0.0, 0.0])
    reference = advance_pose(series.reference_pose[index], twist, times - series.reference_t[index])
    robot = series.robot_pose[series.robot_t >= series.reference_t[0]]
    return times, tracking_error(robot, reference)


def segment_switches(series: BagSeries, jump: float) -> np.ndarray:
    """Stamps at which reference/twist changes by more than ``jump`` (max over v, w)."""
    if series.reference_twist.shape[0] < 2:
        return np.zeros(0)
    change = np.abs(np.diff(series.reference_twist, axis=0)).max(axis=1)
    return series.reference_twist_t[1:][change > jump]
