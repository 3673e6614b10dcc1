"""Node parameters declared once, as a frozen dataclass (the demo_nodes_py pattern, typed).

Each node describes its parameters ONCE as a frozen dataclass whose fields are built with
:func:`param` (default, description, range, read-only flag, allowed choices). :class:`ConfiguredNode`
declares them with a ``ParameterDescriptor``, reads them back into the dataclass (whose
``__post_init__`` may check cross-field constraints) and keeps it in ``self.config``. Invalid
values at start-up raise :class:`ParameterError` (``runtime.run_node`` logs it and exits 1); at
runtime a change is validated in the on-set callback (``SetParametersResult(successful=False,
reason=...)`` refuses it and the old configuration stays in force) and applied in the post-set
callback, as rclpy's own demos do.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from selftrig_ros.core.errors import SelftrigError
from selftrig_ros.nodes.diagnostics import Diagnostics
from selftrig_ros.nodes.runtime import EXECUTORS, relay_errors


class ParameterError(SelftrigError, ValueError):
    """A node parameter is invalid; the message names the parameter and the reason."""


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
        array = Parameter.Type.STRING_ARRAY if isinstance(default[0], str) else Parameter.Type.DOUBLE_ARRAY
        descriptor.type = array.value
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

    #: Whether the node's callbacks still run after SIGINT/SIGTERM (nodes.runtime.relay_errors):
    #: only a node that drains what is queued (the recorder) sets it.
    drains_after_stop = False

    def __init__(self, node_name: str, params: type, *, owns_sim_time: bool = False, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        use_sim_time = self.get_parameter("use_sim_time").value
        if owns_sim_time and use_sim_time:
            raise ParameterError(f"parameter use_sim_time=true: {node_name} owns sim time (it publishes /clock) "
                                 "and runs on the wall clock; set use_sim_time false")
        self._params_cls = params
        # Not in the node's dataclass: how the node spins is not part of what it computes.
        self.declare_parameter("executor", "events", ParameterDescriptor(
            type=Parameter.Type.STRING.value, read_only=True,
            description="executor the node spins on: events (rclpy.experimental.EventsExecutor: about half "
                        "the CPU per message) or single (rclpy's SingleThreadedExecutor); nodes.runtime"))
        if self.get_parameter("executor").value not in EXECUTORS:
            raise ParameterError(f"parameter executor={self.get_parameter('executor').value!r} is not one of "
                                 f"{', '.join(EXECUTORS)}")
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

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        """Node.create_timer whose callback's errors end the node (nodes.runtime.relay_errors)."""
        return super().create_timer(timer_period_sec, relay_errors(self, callback), *args, **kwargs)

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        """Node.create_subscription whose callback's errors end the node (nodes.runtime.relay_errors)."""
        return super().create_subscription(msg_type, topic, relay_errors(self, callback), *args, **kwargs)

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
