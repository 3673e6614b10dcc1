"""How a node's parameters become its ProblemConfig: ``problem`` + ``problem_set`` + the explicit ones.

``problem`` names a preset (``paper``, ``tradeoff``) or a problem YAML file; ``problem_set`` holds
``KEY=VALUE`` overrides separated by ``;`` (the ``selftrig --set`` form, e.g.
``tau_max=constant:0.25; cost.sampling_cost=5``). The node parameters that duplicate problem
fields (core.problem.NODE_PARAMETERS: k1, k2, k3, tau_min, e_w_half_width, nu_half_width,
tau_max, tau_max_value) are checked, not applied: one that is given explicitly and disagrees
with the problem is refused at start-up, naming the parameter and both values. One that is
not given keeps its declared default as its ROS value, and the problem's value is used.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Collection

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.problem import NODE_PARAMETERS, check_node_parameters, load_problem, split_overrides


def explicit_parameters(node: Any) -> frozenset[str] | None:
    """Names of the parameters ``node`` was given (parameter files, ``-p``, launch, ``parameter_overrides``).

    rclpy keeps them in ``Node._parameter_overrides`` and has no public accessor; None when that
    attribute is absent (then :func:`node_problem` treats values that differ from their
    declared default as given).
    """
    overrides = getattr(node, "_parameter_overrides", None)
    return None if overrides is None else frozenset(overrides)


def problem_source(config: Any) -> str:
    """How the problem of a parameter dataclass was given, for messages: ``paper`` or ``paper; tau_max=mati``."""
    overrides = split_overrides(config.problem_set)
    return "; ".join([config.problem, *overrides])


def node_problem(config: Any, explicit: Collection[str] | None = None) -> ProblemConfig:
    """The ProblemConfig of a node's parameter dataclass ``config`` (fields ``problem``, ``problem_set``).

    Parameters
    ----------
    config : the node's frozen parameter dataclass.
    explicit : names of the parameters given explicitly (:func:`explicit_parameters`); None = every
        problem parameter whose value differs from its dataclass default.

    Raises
    ------
    ConfigError
        The problem cannot be loaded, or an explicit parameter disagrees with it (named, with both values).
    """
    problem = load_problem(config.problem, split_overrides(config.problem_set))
    fields = {f.name: f for f in dataclasses.fields(config) if f.name in NODE_PARAMETERS}
    if explicit is None:
        explicit = [name for name, f in fields.items() if getattr(config, name) != f.default]
    given = {name: getattr(config, name) for name in explicit if name in fields}
    check_node_parameters(problem, given, source=problem_source(config))
    return problem
