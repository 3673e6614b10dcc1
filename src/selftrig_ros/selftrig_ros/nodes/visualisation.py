"""The robots as the ecosystem's viewers expect them: nav_msgs/Odometry and a nav_msgs/Path trail.

RViz and Foxglove draw an Odometry as a pose with its velocity and a Path as a line; the
contract's PoseStamped streams stay the ground truth (every grid sample), these are a thinned
copy for viewing: every ``every``-th pose sample as ``<prefix>/odom`` (header frame ``odom``,
child frame the robot's body frame, twist in the body frame: linear.x = v, angular.z = w) and,
every ``PATH_EVERY`` of those, the last ``TRAIL_LENGTH`` of them as ``<prefix>/path``.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node

from selftrig_ros.nodes.messages import WORLD_FRAME, to_stamp, topic_qos, yaw_to_quaternion

PATH_EVERY = 10
TRAIL_LENGTH = 600


class TrailPublisher:
    """Odometry and Path of one robot from its pose samples (``every`` = 0: nothing is published).

    Parameters
    ----------
    node : the publishing node.
    odom_topic, path_topic : e.g. topics.ROBOT_ODOM, topics.ROBOT_PATH.
    child_frame : the robot's body frame (``base_link``, ``reference_link``).
    every : publish one Odometry per this many calls of :meth:`add`.
    """

    def __init__(self, node: Node, odom_topic: str, path_topic: str, child_frame: str, every: int) -> None:
        self._node, self._child_frame, self._every = node, child_frame, every
        self._odom_topic, self._path_topic = odom_topic, path_topic
        self._samples = self._odometries = 0
        self._trail: deque[PoseStamped] = deque(maxlen=TRAIL_LENGTH)
        if every:
            self._odom_pub = node.create_publisher(Odometry, odom_topic, topic_qos(odom_topic))
            self._path_pub = node.create_publisher(Path, path_topic, topic_qos(path_topic))

    def add(self, t_ns: int, pose: np.ndarray, twist: np.ndarray, diagnostics) -> None:
        """One pose sample (x [m], y [m], theta [rad]) with the body twist (v [m/s], w [rad/s])."""
        if not self._every:
            return
        self._samples += 1
        if (self._samples - 1) % self._every:
            return
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = to_stamp(t_ns), WORLD_FRAME, self._child_frame
        p = odom.pose.pose
        p.position.x, p.position.y = float(pose[0]), float(pose[1])
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = yaw_to_quaternion(float(pose[2]))
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = float(twist[0]), float(twist[1])
        self._odom_pub.publish(odom)
        diagnostics.published(self._odom_topic)
        self._trail.append(PoseStamped(header=odom.header, pose=p))
        self._odometries += 1
        if (self._odometries - 1) % PATH_EVERY == 0:
            self._path_pub.publish(Path(header=odom.header, poses=list(self._trail)))
            diagnostics.published(self._path_topic)
