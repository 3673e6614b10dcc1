"""The topic contract (docs/design.md section 3) as data: the single source of truth for names and types.

Every node, the recorder and the inspection CLI import :data:`TOPICS` instead of spelling topic
names or message types themselves. Names are relative (resolved in the node's namespace) except
``/clock`` and ``/diagnostics``, which are global by ROS convention, and ``/selftrig/readiness``:
one run per ROS domain has one time base (plant_sim's /clock) and one start-up handshake, however
many robots (namespaces) it has.

This module does not import rclpy or any message package: :func:`message_class` imports the
Python message class lazily, so that offline tools can read the table without a ROS install.
"""

from __future__ import annotations

import importlib
from typing import NamedTuple


# The names, for code: nodes, tools and tests spell a topic through these, never as a literal.
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
REFERENCE_POSE = "reference/pose"
REFERENCE_TWIST = "reference/twist"
ROBOT_POSE = "robot/pose"
CMD_VEL = "cmd_vel"
MEASUREMENT = "selftrig/measurement"
REFERENCE_MEASUREMENT = "selftrig/reference_measurement"
ESTIMATE = "selftrig/estimate"
NEXT_TRANSMISSION = "selftrig/next_transmission"
TAU = "selftrig/tau"
TRANSMISSION_LOST = "selftrig/transmission_lost"
TRUE_ERROR = "selftrig/true_error"
PARTICLES = "selftrig/particles"
READINESS = "/selftrig/readiness"
ROBOT_ODOM = "robot/odom"
ROBOT_PATH = "robot/path"
REFERENCE_ODOM = "reference/odom"
REFERENCE_PATH = "reference/path"


class TopicSpec(NamedTuple):
    """One row of the topic contract.

    Attributes
    ----------
    type_name : ROS 2 interface name as written in bags, e.g. ``'geometry_msgs/msg/PoseStamped'``.
    class_path : import path of the Python message class, e.g. ``'geometry_msgs.msg.PoseStamped'``.
    description : who publishes it, when, and what the fields carry (with units).
    """

    type_name: str
    class_path: str
    description: str


TOPICS: dict[str, TopicSpec] = {
    CLOCK: TopicSpec(
        "rosgraph_msgs/msg/Clock", "rosgraph_msgs.msg.Clock",
        "plant_sim -> all: sim time at a fixed sim-time rate (use_sim_time on every node).",
    ),
    REFERENCE_POSE: TopicSpec(
        "geometry_msgs/msg/PoseStamped", "geometry_msgs.msg.PoseStamped",
        "reference_generator: ground-truth pose of R2 at a fixed rate (position [m], yaw quaternion).",
    ),
    REFERENCE_TWIST: TopicSpec(
        "geometry_msgs/msg/TwistStamped", "geometry_msgs.msg.TwistStamped",
        "reference_generator: true reference velocity w_p at a fixed rate "
        "(linear.x = v_r [m/s], angular.z = w_r [rad/s]).",
    ),
    ROBOT_POSE: TopicSpec(
        "geometry_msgs/msg/PoseStamped", "geometry_msgs.msg.PoseStamped",
        "plant_sim: ground-truth pose of R1 at a fixed rate (position [m], yaw quaternion).",
    ),
    ROBOT_ODOM: TopicSpec(
        "nav_msgs/msg/Odometry", "nav_msgs.msg.Odometry",
        "plant_sim, for viewers (RViz, Foxglove): every odometry_every-th robot/pose sample as Odometry "
        "(frame odom, child base_link, twist = the held input: linear.x = v, angular.z = w).",
    ),
    ROBOT_PATH: TopicSpec(
        "nav_msgs/msg/Path", "nav_msgs.msg.Path",
        "plant_sim, for viewers: R1's trail, the last 600 robot/odom poses, every 10th robot/odom sample.",
    ),
    REFERENCE_ODOM: TopicSpec(
        "nav_msgs/msg/Odometry", "nav_msgs.msg.Odometry",
        "reference_generator, for viewers: every odometry_every-th reference sample as Odometry (frame odom, "
        "child reference_link, twist = w_p).",
    ),
    REFERENCE_PATH: TopicSpec(
        "nav_msgs/msg/Path", "nav_msgs.msg.Path",
        "reference_generator, for viewers: R2's trail, as robot/path.",
    ),
    CMD_VEL: TopicSpec(
        "geometry_msgs/msg/TwistStamped", "geometry_msgs.msg.TwistStamped",
        "trigger_controller -> plant_sim: held input u once per transmission "
        "(linear.x = v [m/s], angular.z = w [rad/s]).",
    ),
    MEASUREMENT: TopicSpec(
        "geometry_msgs/msg/Vector3Stamped", "geometry_msgs.msg.Vector3Stamped",
        "plant_sim sensor, only at transmissions: y_hat = x + nu in R1's body frame "
        "(x = x1 [m], y = x2 [m], z = x3 [rad]); the stamp is the transmission instant t_i.",
    ),
    REFERENCE_MEASUREMENT: TopicSpec(
        "geometry_msgs/msg/TwistStamped", "geometry_msgs.msg.TwistStamped",
        "plant_sim sensor, only at transmissions: w_hat_p (linear.x [m/s], angular.z [rad/s]), "
        "same stamp as selftrig/measurement.",
    ),
    ESTIMATE: TopicSpec(
        "geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs.msg.PoseWithCovarianceStamped",
        "particle_filter, after each transmission: estimate of x (position.x = x1, position.y = x2, "
        "yaw = x3) with covariance.",
    ),
    NEXT_TRANSMISSION: TopicSpec(
        "std_msgs/msg/Header", "std_msgs.msg.Header",
        "trigger_controller -> sensor, after each decision, latched: stamp = scheduled t_{i+1}.",
    ),
    TAU: TopicSpec(
        "geometry_msgs/msg/Vector3Stamped", "geometry_msgs.msg.Vector3Stamped",
        "trigger_controller, after each decision (inspection): stamp = t_i, x = chosen tau_i [s], "
        "y = tau_max(x_hat, w_hat_p) at that decision [s], z = tau_min [s]. A stamped type is used "
        "because std_msgs/Float64 carries no time.",
    ),
    TRANSMISSION_LOST: TopicSpec(
        "std_msgs/msg/Header", "std_msgs.msg.Header",
        "plant_sim -> particle_filter, trigger_controller: a transmission the link dropped "
        "(stamp = its instant t_i, frame_id = 'base_link'); stands for the receiver's deadline expiry, "
        "reported deterministically so that the filter predicts and the controller decides again.",
    ),
    TRUE_ERROR: TopicSpec(
        "geometry_msgs/msg/Vector3Stamped", "geometry_msgs.msg.Vector3Stamped",
        "plant_sim, at every transmission instant (inspection, ground truth): x before noise in R1's "
        "body frame 'base_link' (x = x1 [m], y = x2 [m], z = x3 [rad]); stamp = t_i, also for lost ones.",
    ),
    PARTICLES: TopicSpec(
        "geometry_msgs/msg/PoseArray", "geometry_msgs.msg.PoseArray",
        "particle_filter, after each transmission when publish_particles is true (inspection): the first "
        "particles_max particles, position.x = x1, position.y = x2, yaw = x3; weights not carried.",
    ),
    READINESS: TopicSpec(
        "diagnostic_msgs/msg/DiagnosticStatus", "diagnostic_msgs.msg.DiagnosticStatus",
        "every node of a run, latched, at start-up (nodes.readiness): name = the node, level OK when "
        "all its endpoints matched their declared peers, message = what it still waits for, values "
        "publishes / subscribes / ready_for (space-separated names) and, from plant_sim, state "
        "(waiting, go, running).",
    ),
    DIAGNOSTICS: TopicSpec(
        "diagnostic_msgs/msg/DiagnosticArray", "diagnostic_msgs.msg.DiagnosticArray",
        "every node at 1 Hz: counters, latencies, rejects.",
    ),
}

#: Topics whose publisher is latched (transient-local durability): a late subscriber, e.g. the
#: recorder, must request transient-local too to receive the last sample.
LATCHED_TOPICS: frozenset[str] = frozenset({NEXT_TRANSMISSION, READINESS})


def topic_spec(topic: str) -> TopicSpec:
    """Row of :data:`TOPICS` for ``topic``, accepting ``'/robot/pose'`` as well as ``'robot/pose'``,
    and a relative contract topic in a namespace (a fleet's ``'robot2/robot/pose'``).

    Raises
    ------
    KeyError
        When the topic is not part of the contract; the message names it and lists the known ones.
    """
    if topic in TOPICS:
        return TOPICS[topic]
    relative = topic.lstrip("/")
    if relative in TOPICS:
        return TOPICS[relative]
    if "/" + relative in TOPICS:
        return TOPICS["/" + relative]
    parts = relative.split("/")
    for start in range(1, len(parts)):
        name = "/".join(parts[start:])
        if name in TOPICS:
            return TOPICS[name]
    raise KeyError(f"topic {topic!r} is not in the topic contract; known topics: {', '.join(TOPICS)}")


def message_class(class_path: str) -> type:
    """Import a message class from its dotted path, e.g. ``'geometry_msgs.msg.PoseStamped'``.

    Raises
    ------
    ValueError
        When the path is malformed or names no importable class (the path is in the message).
    """
    module_name, _, class_name = class_path.rpartition(".")
    if not module_name:
        raise ValueError(f"message class path {class_path!r} must look like 'package.msg.Type'")
    try:
        return getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"cannot import message class {class_path!r}: {exc}") from exc


def type_name_to_class_path(type_name: str) -> str:
    """``'geometry_msgs/msg/PoseStamped'`` -> ``'geometry_msgs.msg.PoseStamped'``.

    Raises
    ------
    ValueError
        When ``type_name`` is not of the form ``package/msg/Type``.
    """
    parts = type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type {type_name!r} must look like 'package/msg/Type'")
    return ".".join(parts)
