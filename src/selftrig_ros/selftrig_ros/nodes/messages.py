"""Message helpers of the topic contract: QoS, stamps, frames, quaternions, value tuples.

Frames (fixed by the topic contract, see README): ``odom`` is the world frame of robot/pose and
reference/pose; ``base_link`` is R1's body frame (measurement, estimate, cmd_vel);
``reference_link`` is R2's body frame (reference/twist and selftrig/reference_measurement:
linear.x = v_r, angular.z = w_r).
"""

from __future__ import annotations

import math

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from selftrig_ros.topics import LATCHED_TOPICS, TOPICS, message_class

WORLD_FRAME = "odom"
ROBOT_FRAME = "base_link"
REFERENCE_FRAME = "reference_link"
NS_PER_S = 1_000_000_000
#: Largest magnitude accepted in any received float. Nothing in this problem comes near it (the
#: error domain is +-100 m, a 3600 s run at 2 m/s covers 7200 m); beyond it a value is garbage
#: that would overflow the exact flow (sin/cos of huge angles, inf poses) downstream.
MAX_ABS_VALUE = 1e6


#: Writer history of the grid streams (/clock, robot/pose, reference/*). A reliable keep-last
#: writer keeps only its last ``depth`` samples for a reader that has not acknowledged them: at
#: 10x, /clock runs at 1 kHz of wall time, so the default depth of 10 lost every sample of a
#: recorder stall longer than 10 ms (a one-hour run lost 198 of 360001 /clock samples that way,
#: every other topic complete). 2000 samples (2 s at 10x) were not enough for the 1.5 s SIGSTOP
#: of tests/test_faults_recorder.py beside a CPU hog (1 run in 12 lost 6 /clock samples from the
#: start of the stall): the resumed recorder acknowledges only after the retransmissions reached
#: it. 5000 hold 5 s of /clock at 10x, 1.25 s at 40x.
GRID_STREAM_DEPTH = 5000


#: Default history of the contract's endpoints. For a writer it is how many samples a reader
#: may fall behind before it loses one: a reliable keep-last writer replaces unacknowledged
#: samples. With 10, a recorder frozen for 1.5 s at 10x lost the ~20 transmissions (measurement,
#: command, estimate, tau, true error) of that time while the graph ran on
#: (tests/test_faults_recorder.py). Memory is only used by what is actually unacknowledged.
HISTORY_DEPTH = 1000


def topic_qos(topic: str, depth: int = HISTORY_DEPTH, latched_depth: int = 1) -> QoSProfile:
    """Reliable keep-last QoS; transient-local (latched) for the topics in LATCHED_TOPICS.

    Every publisher of the contract is reliable, so a reliable subscription matches all of them.
    Latched topics keep ``latched_depth`` samples (1 for a readiness declaration, whose last
    sample is all that counts; the controller's schedules keep a history; observers such as the
    recorder pass their queue depth so a burst of schedules is not collapsed).
    """
    latched = topic.lstrip("/") in LATCHED_TOPICS
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=latched_depth if latched else depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def contract_class(topic: str) -> type:
    """Message class of a topic of the contract (selftrig_ros.topics.TOPICS)."""
    return message_class(TOPICS[topic].class_path)


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def to_stamp(nanoseconds: int):
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time."""
    return Time(nanoseconds=int(nanoseconds)).to_msg()


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` [rad] about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def quaternion_to_yaw(q) -> float:
    """Yaw [rad] of a quaternion message (the rotation about z of a planar pose)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose_values(pose) -> tuple[float, ...]:
    """Every float of a geometry_msgs/Pose, for the finiteness check."""
    p, q = pose.position, pose.orientation
    return p.x, p.y, p.z, q.x, q.y, q.z, q.w


def twist_values(twist) -> tuple[float, ...]:
    """Every float of a geometry_msgs/Twist."""
    return twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z


class ReferencePairs:
    """Pairs reference/pose and reference/twist samples by stamp; keeps the newest complete sample.

    The generator publishes the two halves of a sample with one stamp (twist first); a receiver
    needs both: R2's pose is extrapolated along its arc with the twist of the same instant.
    """

    def __init__(self) -> None:
        self.latest: tuple[int, np.ndarray, np.ndarray] | None = None  # (stamp [ns], pose (3,), twist (2,))
        self._halves: dict[int, dict] = {}

    def add(self, stamp: int, *, pose: np.ndarray | None = None, twist: np.ndarray | None = None) -> bool:
        """Store one half; True when it completed a sample that is now :attr:`latest`."""
        entry = self._halves.setdefault(stamp, {})
        entry.update({k: v for k, v in (("pose", pose), ("twist", twist)) if v is not None})
        if "pose" not in entry or "twist" not in entry:
            return False
        del self._halves[stamp]
        # Unpaired halves older than a complete sample will never be used.
        for old in [s for s in self._halves if s < stamp]:
            del self._halves[old]
        if self.latest is not None and stamp < self.latest[0]:
            return False
        self.latest = (stamp, entry["pose"], entry["twist"])
        return True
