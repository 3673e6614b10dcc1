"""Shared machinery of every selftrig node: parameters, validation, diagnostics, the main loop.

Parameters
----------
Each node describes its parameters ONCE as a frozen dataclass whose fields are built with
:func:`param` (default, description, range, read-only flag, allowed choices). :class:`ConfiguredNode`
declares them with a ``ParameterDescriptor``, reads them back into the dataclass (whose
``__post_init__`` may check cross-field constraints) and keeps it in ``self.config``. Invalid
values at start-up raise :class:`ParameterError` (``run_node`` logs it and exits 1); at runtime
``set_parameters`` is answered with ``SetParametersResult(successful=False, reason=...)`` and the
old configuration stays in force.

Validation
----------
:class:`MessageGate` checks every received message: finite values no larger than
:data:`MAX_ABS_VALUE` in magnitude, the documented frame_id, the stamp neither in the future
(beyond ``max_future``) nor older than ``max_age`` relative to the node clock, and a stamp earlier
than the last accepted one on its topic: a restarted simulation (the node clock went back too),
which calls the node's reset hook, or else a replayed/reordered message, which is rejected. Rejects are counted per (topic, reason) in /diagnostics and logged with a
throttled warning; a subscriber never raises.

Frames (fixed by the topic contract, see README)
------------------------------------------------
``odom`` is the world frame of robot/pose and reference/pose; ``base_link`` is R1's body frame
(measurement, estimate, cmd_vel); ``reference_link`` is R2's body frame (reference/twist and
selftrig/reference_measurement: linear.x = v_r, angular.z = w_r).
"""

from __future__ import annotations

import dataclasses
import faulthandler
import gc
import math
import os
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.signals import SignalHandlerOptions
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from selftrig_ros.core.errors import SelftrigError
from selftrig_ros.topics import LATCHED_TOPICS, TOPICS, message_class

WORLD_FRAME = "odom"
ROBOT_FRAME = "base_link"
REFERENCE_FRAME = "reference_link"
NS_PER_S = 1_000_000_000
#: Largest magnitude accepted in any received float. Nothing in this problem comes near it (the
#: error domain is +-100 m, a 3600 s run at 2 m/s covers 7200 m); beyond it a value is garbage
#: that would overflow the exact flow (sin/cos of huge angles, inf poses) downstream.
MAX_ABS_VALUE = 1e6


class ParameterError(SelftrigError, ValueError):
    """A node parameter is invalid; the message names the parameter and the reason."""


class RunComplete(Exception):
    """Raised from a callback when the node has finished its work (the plant reached `duration`)."""


# ------------------------------------------------------------------------------------ parameters


def param(default: Any, description: str, *, low: float | None = None, high: float | None = None,
          read_only: bool = True, choices: Sequence[str] | None = None) -> Any:
    """A dataclass field that is also a ROS parameter.

    Parameters
    ----------
    default : value used when no override is given; its type fixes the ROS parameter type
        (bool, int, float, str, or a non-empty tuple of floats -> double array, of strings ->
        string array).
    description : shown by ``ros2 param describe``; say the unit.
    low, high : inclusive range, enforced by rclpy through the descriptor (scalars only).
    read_only : True when changing the value at runtime makes no sense (the default).
    choices : allowed values of a string parameter (checked when the config is built).
    """
    return dataclasses.field(default=default, metadata={
        "description": description, "low": low, "high": high, "read_only": read_only,
        "choices": tuple(choices) if choices else None})


_ROS_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER, float: Parameter.Type.DOUBLE,
              str: Parameter.Type.STRING}


def _descriptor(field: dataclasses.Field) -> ParameterDescriptor:
    meta = field.metadata
    default = field.default
    description = meta["description"]
    if meta["choices"]:
        description += f" (one of: {', '.join(meta['choices'])})"
    descriptor = ParameterDescriptor(name=field.name, description=description, read_only=meta["read_only"])
    if isinstance(default, tuple):
        descriptor.type = (Parameter.Type.STRING_ARRAY if isinstance(default[0], str) else Parameter.Type.DOUBLE_ARRAY).value
    else:
        descriptor.type = _ROS_TYPES[type(default)].value
    if meta["low"] is not None or meta["high"] is not None:
        low = -math.inf if meta["low"] is None else meta["low"]
        high = math.inf if meta["high"] is None else meta["high"]
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"parameter {field.name}: a range needs a numeric default")
        if isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        descriptor.additional_constraints = f"{low:g} <= {field.name} <= {high:g}"
    return descriptor


def build_config(cls: type, values: dict[str, Any]):
    """Instantiate the parameter dataclass ``cls`` from ROS values, checking choices.

    Raises
    ------
    ParameterError
        Naming the parameter (choices) or carrying the dataclass' own reason (cross-field checks).
    """
    kwargs = {}
    for field in dataclasses.fields(cls):
        value = values[field.name]
        if isinstance(field.default, tuple):
            value = tuple((str if isinstance(field.default[0], str) else float)(v) for v in value)
        choices = field.metadata["choices"]
        if choices and value not in choices:
            raise ParameterError(f"parameter {field.name}={value!r} is not one of {', '.join(choices)}")
        kwargs[field.name] = value
    try:
        return cls(**kwargs)
    except (SelftrigError, ValueError, TypeError) as exc:
        raise ParameterError(f"invalid parameters: {exc}") from exc


class ConfiguredNode(Node):
    """A node whose parameters are a frozen dataclass (``self.config``), with /diagnostics.

    Subclasses pass their dataclass as ``params`` and may override :meth:`check_parameters`
    (raise ``ParameterError``/``ValueError`` to refuse a configuration, e.g. one the core objects
    reject) and :meth:`apply_parameters` (take a validated runtime change into effect).

    Raises
    ------
    ParameterError
        At construction, when a parameter override has the wrong type, is out of range or the
        configuration is inconsistent.
    """

    def __init__(self, node_name: str, params: type, *, owns_sim_time: bool = False, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        use_sim_time = self.get_parameter("use_sim_time").value
        if owns_sim_time and use_sim_time:
            raise ParameterError(f"parameter use_sim_time=true: {node_name} owns sim time (it publishes /clock) "
                                 "and runs on the wall clock; set use_sim_time false")
        self._params_cls = params
        names = []
        for field in dataclasses.fields(params):
            descriptor = _descriptor(field)
            default = list(field.default) if isinstance(field.default, tuple) else field.default
            try:
                self.declare_parameter(field.name, default, descriptor)
            except (InvalidParameterTypeException, InvalidParameterValueException, ParameterException) as exc:
                raise ParameterError(f"parameter {field.name}: {exc}") from exc
            names.append(field.name)
        self._param_names = frozenset(names)
        config = build_config(params, {name: self.get_parameter(name).value for name in names})
        self.check_parameters(config)
        self.config = config
        self.diagnostics = Diagnostics(self)
        self._pending_config = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        """Node.create_publisher without rclpy's default QoS-event handlers.

        Each handler is a waitable that the Python executor visits on every wake-up (about 4 us
        each here, two per publisher). They only log that a subscriber offers incompatible QoS or
        type, which that subscriber's own handlers (ours keep theirs) report as well.
        """
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(msg_type, topic, qos_profile, **kwargs)

    def check_parameters(self, config) -> None:
        """Raise ParameterError when ``config`` cannot be used (hook; default: accept).

        Called at start-up and, for a runtime change, from the on-set callback: validate only
        (the change may still be refused by another callback); :meth:`apply_parameters` runs
        once it is in force.
        """

    def apply_parameters(self, config) -> None:
        """Take a validated runtime parameter change into effect (hook; default: store only)."""

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Validate a change (rclpy's on-set callback): build and check the new config, apply nothing."""
        for parameter in parameters:
            if parameter.name == "use_sim_time" and parameter.value != self.get_parameter("use_sim_time").value:
                self.diagnostics.count("parameter_changes_rejected")
                return SetParametersResult(successful=False, reason=(
                    f"use_sim_time cannot change at runtime (to {parameter.value!r}): every received stamp is "
                    "judged against this node's clock; restart the node with the other value"))
        values = {name: self.get_parameter(name).value for name in self._param_names}
        values.update({p.name: p.value for p in parameters if p.name in self._param_names})
        try:
            config = build_config(self._params_cls, values)
            self.check_parameters(config)
        except (SelftrigError, ValueError, TypeError) as exc:
            self.diagnostics.count("parameter_changes_rejected")
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending_config = config
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        """Apply a change once every on-set callback accepted it (rclpy's post-set callback)."""
        config, self._pending_config = self._pending_config, None
        if config is None or config == self.config:
            return
        self.config = config
        self.apply_parameters(config)
        self.diagnostics.count("parameter_changes_applied")


# ------------------------------------------------------------------------------------ messages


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


class MessageGate:
    """Validates received messages against the node clock; counts and logs rejects.

    Parameters
    ----------
    node : the owning node (its clock is the reference unless ``now_ns`` is given).
    diagnostics : where received / rejected counts go.
    max_future : a stamp may lead the node clock by at most this [s] (the /clock and data
        messages travel on different topics, so a sample can overtake the clock tick).
    max_age : a stamp may lag the node clock by at most this [s] (0 disables the check).
    on_time_reset : called with the topic when a stamp is earlier than the last accepted one on
        that topic *and* the node clock is earlier than when that one was accepted (the simulation
        restarted);
        the message is then accepted as the first one. A stamp going back while the clock did not
        is a replayed or reordered message: rejected (``out_of_order``), nothing is reset.
    now_ns : clock override (the plant judges stamps against the sim time it owns).
    """

    def __init__(self, node: Node, diagnostics: "Diagnostics", *, max_future: float, max_age: float,
                 on_time_reset: Callable[[str], None] | None = None,
                 now_ns: Callable[[], int] | None = None) -> None:
        self._node = node
        self._diagnostics = diagnostics
        self.max_future_ns = int(max_future * NS_PER_S)
        self.max_age_ns = int(max_age * NS_PER_S)
        self._on_time_reset = on_time_reset
        self._now_ns = now_ns or (lambda: node.get_clock().now().nanoseconds)
        # topic -> (stamp, node clock) of its last accepted message [ns].
        self._last_ns: dict[str, tuple[int, int]] = {}

    def accept(self, topic: str, header, values: Iterable[float], frame: str | None, *,
               allow_future: bool = False) -> int | None:
        """Stamp of ``header`` in ns when the message is valid, else None (rejected and counted).

        Parameters
        ----------
        topic : topic name for counters and logs.
        header : std_msgs/Header of the message.
        values : every float the node uses from the message (checked finite).
        frame : the documented frame_id, or None when the topic carries none.
        allow_future : skip the future check (schedules are stamped with a future instant).
        """
        self._diagnostics.received(topic)
        values = tuple(values)
        if not all(math.isfinite(v) for v in values):
            return self.reject(topic, "non_finite", f"non-finite value in {values}")
        if any(abs(v) > MAX_ABS_VALUE for v in values):
            return self.reject(topic, "out_of_range", f"a value exceeds {MAX_ABS_VALUE:g} in magnitude: {values}")
        if frame is not None and header.frame_id != frame:
            return self.reject(topic, "wrong_frame", f"frame_id {header.frame_id!r}, expected {frame!r}")
        stamp = stamp_ns(header.stamp)
        now = self._now_ns()
        if not allow_future and stamp - now > self.max_future_ns:
            return self.reject(topic, "future_stamp",
                               f"stamp {stamp / NS_PER_S:.6f} s is ahead of the clock {now / NS_PER_S:.6f} s")
        if self.max_age_ns > 0 and now - stamp > self.max_age_ns:
            return self.reject(topic, "stale_stamp",
                               f"stamp {stamp / NS_PER_S:.6f} s is older than {self.max_age_ns / NS_PER_S:g} s "
                               f"at clock {now / NS_PER_S:.6f} s")
        last, clock_then = self._last_ns.get(topic, (None, None))
        if last is not None and stamp < last:
            # Compare clock with clock, not with the stamp: schedules are stamped in the future.
            if now >= clock_then:
                return self.reject(topic, "out_of_order", f"stamp {stamp / NS_PER_S:.6f} s is earlier than the "
                                   f"last accepted {last / NS_PER_S:.6f} s while the clock did not go back")
            self._diagnostics.count("time_resets")
            self._node.get_logger().warning(
                f"{topic}: time went backwards ({last / NS_PER_S:.6f} s -> {stamp / NS_PER_S:.6f} s); resetting")
            self._last_ns.clear()
            if self._on_time_reset is not None:
                self._on_time_reset(topic)
        self._last_ns[topic] = (stamp, now)
        return stamp

    def reject(self, topic: str, reason: str, detail: str) -> None:
        """Count a reject of ``topic`` for ``reason`` and log it (throttled); returns None."""
        self._diagnostics.rejected(topic, reason, detail)
        return None


# ------------------------------------------------------------------------------------ diagnostics


@dataclass
class _Latency:
    count: int = 0
    total: float = 0.0
    maximum: float = 0.0
    last: float = 0.0

    def add(self, seconds: float) -> None:
        self.count += 1
        self.total += seconds
        self.maximum = max(self.maximum, seconds)
        self.last = seconds


class Diagnostics:
    """Counters and latency statistics of one node, published on /diagnostics at 1 Hz (wall time).

    Keys in the DiagnosticStatus: ``received/<topic>``, ``rejected/<topic>/<reason>``,
    ``published/<topic>``, free counters, ``latency/<name>/{count,mean_s,max_s,last_s}`` and
    free-form ``status/<key>`` strings. The level is WARN while a warning is set (:meth:`warn`).
    """

    WARN_THROTTLE_S = 5.0

    def __init__(self, node: Node, period: float = 1.0) -> None:
        self._node = node
        self.counters: dict[str, int] = {}
        self.status: dict[str, str] = {}
        self._latency: dict[str, _Latency] = {}
        self._warning = ""
        self._last_warned: dict[str, float] = {}
        self._publisher = node.create_publisher(DiagnosticArray, "/diagnostics", topic_qos("/diagnostics"))
        self._timer = node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def received(self, topic: str) -> None:
        self.count(f"received/{topic}")

    def published(self, topic: str) -> None:
        self.count(f"published/{topic}")

    def rejected(self, topic: str, reason: str, detail: str) -> None:
        self.count(f"rejected/{topic}/{reason}")
        self.throttled_warning(f"{topic}/{reason}", f"rejected {topic} ({reason}): {detail}")

    def latency(self, name: str, seconds: float) -> None:
        self._latency.setdefault(name, _Latency()).add(seconds)

    def set_status(self, key: str, value: str) -> None:
        self.status[key] = value

    def warn(self, message: str) -> None:
        """Set the persistent warning shown with level WARN (e.g. running on a fallback policy)."""
        self._warning = message

    def throttled_warning(self, key: str, message: str) -> None:
        """Log ``message`` at most once per WARN_THROTTLE_S per ``key`` (wall time)."""
        now = time.monotonic()
        if now - self._last_warned.get(key, -math.inf) >= self.WARN_THROTTLE_S:
            self._last_warned[key] = now
            self._node.get_logger().warning(message)

    def snapshot(self) -> dict[str, str]:
        """All current values as strings (what the next /diagnostics message will carry)."""
        values = {key: str(value) for key, value in sorted(self.counters.items())}
        for name, stats in sorted(self._latency.items()):
            values[f"latency/{name}/count"] = str(stats.count)
            values[f"latency/{name}/mean_s"] = f"{stats.total / max(stats.count, 1):.6f}"
            values[f"latency/{name}/max_s"] = f"{stats.maximum:.6f}"
            values[f"latency/{name}/last_s"] = f"{stats.last:.6f}"
        values.update({f"status/{key}": value for key, value in sorted(self.status.items())})
        return values

    def publish(self) -> None:
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if self._warning else DiagnosticStatus.OK,
            name=self._node.get_fully_qualified_name(), hardware_id="selftrig_ros",
            message=self._warning or "ok",
            values=[KeyValue(key=k, value=v) for k, v in self.snapshot().items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)


# ------------------------------------------------------------------------------------ main loop


def limit_torch_threads() -> None:
    """One intra-op thread: the machine is shared and the nodes' batches are small (docs/design.md 1.4)."""
    import torch

    torch.set_num_threads(1)


SPIN_PERIOD = 0.1
"""Longest wall time [s] between two checks for a pending SIGINT/SIGTERM."""

STOP_LIMIT = 3.0
"""Wall seconds from the first SIGINT/SIGTERM to the end of the process before the stop watchdog
dumps every thread's stack to stderr and ends the process with exit code 1 (a clean stop takes
~0.3 s; ros2 launch escalates to SIGTERM after 5 s, the launcher after 10 s)."""

#: The first SIGINT/SIGTERM (its number), or None. A plain module attribute, set from the signal
#: handler without any lock: a Python signal handler can be interrupted by the next signal's
#: handler (Ctrl-C on ros2 launch delivers two SIGINTs microseconds apart: the terminal's and
#: launch's), so a handler that takes a lock (threading.Event.set does) can wait forever for the
#: lock held by the handler it interrupted, and from then on every SIGINT/SIGTERM handler blocks
#: behind it: the node ignores both until SIGKILL.
_stop_signal: int | None = None
#: True while the node is being built (imports, model files, torch): a signal then raises
#: KeyboardInterrupt at once instead of waiting for the spin loop (``run_node`` exits 0).
_interrupt_startup = False
_watchdog_fds: tuple[int, int] | None = None


def _request_stop(signum, _frame) -> None:
    global _stop_signal
    if _stop_signal is None:
        _stop_signal = signum
    if _interrupt_startup:
        raise KeyboardInterrupt


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM arrived (after :func:`install_stop_signals`)."""
    return _stop_signal is not None


def _stop_watchdog(read_fd: int) -> None:
    """Arm the stop watchdog on the first signal byte written by the C-level signal handler.

    This runs in its own thread, so it arms even while the main thread is blocked in C (rcl, DDS,
    a blocking call in a callback), where the Python-level handler cannot run.
    """
    while True:
        try:
            data = os.read(read_fd, 64)
        except InterruptedError:
            continue
        except OSError:
            return
        if not data:
            return
        if any(byte in (signal.SIGINT, signal.SIGTERM) for byte in data):
            faulthandler.dump_traceback_later(STOP_LIMIT, exit=True)
            return


def install_stop_signals(*, interrupt_startup: bool = True) -> None:
    """SIGINT and SIGTERM set a flag that the spin loops check between bounded spins.

    rclpy's own C-level handlers shut the context down from inside the signal; here a signal
    that arrived while the node was starting or spinning left the process hanging in about 1 of
    10 trials (SIGINT and SIGTERM both ignored from then on). Raising KeyboardInterrupt from a
    Python handler instead ends the node at once, but at any bytecode, including inside the
    recorder's write callback, where it can cut an MCAP record in half (test_recorder once read
    back a truncated bag after a clean exit 0). A flag checked every :data:`SPIN_PERIOD` ends
    the node within 0.1 s, between callbacks. The flag is a plain attribute, not a lock-taking
    ``threading.Event`` (see :data:`_stop_signal`).

    Until :func:`spin_until_stopped` starts, with ``interrupt_startup``, a signal raises
    KeyboardInterrupt instead (nothing is half-written yet; building a node can take seconds,
    e.g. importing torch), which :func:`run_node` turns into a clean exit 0.

    Every stop is bounded: the first SIGINT/SIGTERM also arms a watchdog (a thread woken through
    ``signal.set_wakeup_fd``, then ``faulthandler.dump_traceback_later``) that, if the process
    is still alive :data:`STOP_LIMIT` seconds later, writes the stack of every thread to stderr
    and exits with code 1: a hang then says where it is instead of waiting for SIGKILL.

    SIGQUIT writes the stack of every thread to stderr (faulthandler, at C level, so it works
    while the main thread is blocked in rcl or DDS): the launcher sends it to a node that did not
    stop on SIGINT and SIGTERM, so its log shows where it hung.
    """
    global _stop_signal, _interrupt_startup, _watchdog_fds
    faulthandler.register(signal.SIGQUIT, all_threads=True)
    _stop_signal = None
    _interrupt_startup = interrupt_startup
    if _watchdog_fds is None:
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        _watchdog_fds = (read_fd, write_fd)
        threading.Thread(target=_stop_watchdog, args=(read_fd,), name="selftrig-stop-watchdog", daemon=True).start()
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    signal.set_wakeup_fd(_watchdog_fds[1], warn_on_full_buffer=False)


def init_without_signal_handlers(args: list[str] | None, *, interrupt_startup: bool = True) -> None:
    install_stop_signals(interrupt_startup=interrupt_startup)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


def spin_until_stopped(executor, *, deadline: float = math.inf) -> None:
    """Spin ``executor`` until SIGINT/SIGTERM, its context shuts down or ``deadline`` (monotonic).

    Every wait is bounded by :data:`SPIN_PERIOD`; from here on a signal only sets the flag, so
    it never interrupts a callback.
    """
    global _interrupt_startup
    _interrupt_startup = False
    if stop_requested():
        return
    while executor.context.ok() and not stop_requested():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        executor.spin_once(timeout_sec=min(SPIN_PERIOD, remaining))


def wait_for_all_acked(publishers, timeout: float) -> bool:
    """Wait until every reliable reader acknowledged what ``publishers`` sent, at most ``timeout``
    wall seconds in all, in slices of :data:`SPIN_PERIOD`; a SIGINT/SIGTERM ends the wait at once.

    For waits inside a callback (the plant's last samples): ``publisher.wait_for_all_acked``
    blocks in DDS and the stop flag is not looked at meanwhile. True when all were acknowledged.
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    pending = list(publishers)
    while pending and not stop_requested():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        if pending[0].wait_for_all_acked(Duration(seconds=min(SPIN_PERIOD, remaining))):
            pending.pop(0)
    return not pending


def shutdown(executor, node) -> None:
    """Tear down in the order rclpy itself uses (its global executor, ros2/demos' composition
    demos): ``executor.shutdown()``, then the node, then the context; each step bounded.

    ``executor.shutdown()`` destroys the executor's guard conditions (its wake-up and its SIGINT
    guard condition) and drops its suspended callback generator. Without it they were left to
    the garbage collector, and ``Executor.__del__`` runs ``self._sigint_gc.destroy()``: when the
    collector finalised that guard condition first (the order of finalisers inside a reference
    cycle is undefined, and the suspended generator makes the executor one), it raised
    ``InvalidHandle: cannot use Destroyable because destruction was requested``, printed as
    ``Exception ignored in: <function Executor.__del__ ...>``. Destroying the context here (not
    at interpreter exit) also takes the DDS participant down while the stop watchdog watches.
    """
    global _interrupt_startup
    _interrupt_startup = False
    context = executor.context if executor is not None else rclpy.utilities.get_default_context()
    if executor is not None:
        executor.shutdown(timeout_sec=SPIN_PERIOD)
    if node is not None:
        node.destroy_node()
    context.try_shutdown()
    context.destroy()
    # Everything with an effect outside the process is closed now. What is left is interpreter
    # exit, whose final garbage collections walk every object torch created: 0.36-0.51 s of the
    # 1 s a stop may take (measured on this 2-core machine, torch imported), 0.14-0.18 s when
    # the survivors are frozen out of them.
    gc.freeze()


def run_node(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """The ros2/demos (demo_nodes_py, Jazzy) main skeleton; returns the process exit code.

    SIGINT and SIGTERM end the spin loop between callbacks (:func:`install_stop_signals`), or
    the start-up at once: a clean exit with code 0. :class:`RunComplete` raised from a callback
    also ends the node with 0. Invalid parameters (:class:`ParameterError`) or other start-up
    errors (model files, ...) are logged and give exit code 1.
    """
    node = executor = None
    code = 0
    try:
        init_without_signal_handlers(args)
        node = node_factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_stopped(executor)
    except (ExternalShutdownException, RunComplete, KeyboardInterrupt):
        pass
    except (SelftrigError, ValueError, OSError) as exc:
        rclpy.logging.get_logger("selftrig").error(f"{type(exc).__name__}: {exc}")
        code = 1
    finally:
        shutdown(executor, node)
    return code
