"""Message helpers of the topic contract: QoS, stamps, frames, quaternions, value tuples.

Frames (fixed by the topic contract, see README): ``odom`` is the world frame of robot/pose and
reference/pose; ``base_link`` is R1's body frame (measurement, estimate, cmd_vel);
``reference_link`` is R2's body frame (reference/twist and selftrig/reference_measurement:
linear.x = v_r, angular.z = w_r).
"""

from __future__ import annotations

import math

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


def topic_qos(topic: str, depth: int = 10, latched_depth: int = 1) -> QoSProfile:
    """Reliable keep-last QoS; transient-local (latched) for the topics in LATCHED_TOPICS.

    Every publisher of the contract is reliable, so a reliable subscription matches all of them.
    Latched topics keep ``latched_depth`` samples (1 for publishers; observers such as the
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
