"""Options shared by the ``selftrig`` subcommands: the problem (``--config``, ``--set``, ``--tau-max``).

Public on purpose: subcommand modules import these and nothing private from each other.
"""

from __future__ import annotations

import argparse

from selftrig_ros.core.problem import DEFAULT_PROBLEM


def add_problem_arguments(parser: argparse.ArgumentParser, *, default: str | None = DEFAULT_PROBLEM,
                          tau_max: bool = True) -> None:
    """Add ``--config NAME_OR_FILE``, repeatable ``--set KEY=VALUE`` and the ``--tau-max SPEC`` shorthand.

    ``default`` is the preset used without ``--config`` (None: the subcommand decides, e.g. the
    graph leaves the parameter file's ``problem`` in force). ``tau_max=False`` leaves out
    ``--tau-max`` (commands that do not use the bound).
    """
    group = parser.add_argument_group("problem", "the control problem (core.problem.load_problem)")
    shown = default if default is not None else "the parameter file's, i.e. paper"
    group.add_argument("--config", default=default, metavar="NAME_OR_FILE",
                       help=f"problem preset (paper, tradeoff) or problem YAML file (default: {shown})")
    group.add_argument("--set", dest="set", action="append", default=[], metavar="KEY=VALUE",
                       help="override one problem field, e.g. --set cost.sampling_cost=0.01, --set cost.q=[1,1,1], "
                            "--set tau_max=constant:0.5 (repeatable, applied in order; VALUE is YAML)")
    if not tau_max:
        return
    group.add_argument("--tau-max", dest="tau_max", default=None, metavar="SPEC",
                       help="shorthand for --set tau_max=SPEC, applied after every --set: lmi | mati | constant:VALUE "
                            "(default: the problem's tau_max)")


def problem_overrides(args: argparse.Namespace) -> list[str]:
    """The ``KEY=VALUE`` overrides of ``args``: every ``--set``, then ``--tau-max`` as ``tau_max=SPEC``."""
    overrides = list(getattr(args, "set", None) or [])
    if getattr(args, "tau_max", None) is not None:
        overrides.append(f"tau_max={args.tau_max}")
    return overrides


def problem_from_args(args: argparse.Namespace):
    """The ProblemConfig of ``--config`` / ``--set`` / ``--tau-max`` (ConfigError naming a bad value)."""
    from selftrig_ros.core.problem import load_problem

    return load_problem(args.config, problem_overrides(args))


def problem_argv(args: argparse.Namespace, *, tau_max: bool = True) -> list[str]:
    """``args``' problem options as argv for another subcommand (demo -> graph, report, figures)."""
    argv = [] if args.config is None else ["--config", str(args.config)]
    for text in getattr(args, "set", None) or []:
        argv += ["--set", text]
    if tau_max and getattr(args, "tau_max", None) is not None:
        argv += ["--tau-max", args.tau_max]
    return argv
