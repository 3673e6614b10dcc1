"""Options shared by the ``selftrig`` subcommands: the problem (``--config``, ``--set``, ``--tau-max``).

Public on purpose: subcommand modules import these and nothing private from each other.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from selftrig_ros.core.problem import DEFAULT_PROBLEM


@dataclass(frozen=True)
class Bounded:
    """argparse ``type=`` for a finite number in a range: ``type=Bounded(float, low=0, strict=True)``.

    argparse reports the refusal as one line naming the option and the value
    (``argument --rate: 'nan' is not a finite number > 0``), exit 2. Every numeric option of every
    subcommand uses one (tests/test_cli_arguments.py checks that, and feeds each the bad values).

    Attributes
    ----------
    kind : int or float.
    low, high : inclusive bounds (None: unbounded on that side).
    strict : the lower bound itself is refused (``> low``).
    strict_high : the upper bound itself is refused (``< high``).
    """

    kind: type = float
    low: float | None = None
    high: float | None = None
    strict: bool = False
    strict_high: bool = False

    @property
    def __name__(self) -> str:  # argparse names the type in some messages
        return self.describe()

    def describe(self) -> str:
        noun = "an integer" if self.kind is int else "a finite number"
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.strict else '>='} {self.low:g}")
        if self.high is not None:
            parts.append(f"{'<' if self.strict_high else '<='} {self.high:g}")
        return f"{noun} {' and '.join(parts)}".strip()

    def __call__(self, text: str):
        try:
            value = self.kind(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not {self.describe()}") from None
        below = self.low is not None and (value < self.low or (self.strict and value == self.low))
        above = self.high is not None and (value > self.high or (self.strict_high and value == self.high))
        if not math.isfinite(value) or below or above:
            raise argparse.ArgumentTypeError(f"{text!r} is not {self.describe()}")
        return value


@dataclass(frozen=True)
class NumberList:
    """argparse ``type=`` for comma-separated numbers, each checked by ``item``:
    ``type=NumberList(Bounded(float, low=0, strict=True))`` parses ``"0.1,0.3"`` to ``(0.1, 0.3)``.

    A refused entry names itself and the list (``argument --periods: 'fast' is not a finite
    number > 0 (in '0.1,fast')``); one line, exit 2, like :class:`Bounded`.

    Attributes
    ----------
    item : the check of every entry.
    count : exactly this many entries (None: one or more).
    distinct : no value twice (a sweep that lists a value twice is a typo).
    """

    item: Bounded = Bounded(float)
    count: int | None = None
    distinct: bool = False

    @property
    def __name__(self) -> str:
        return self.describe()

    def describe(self) -> str:
        how_many = "one or more" if self.count is None else str(self.count)
        different = ", all different" if self.distinct else ""
        return f"{how_many} comma-separated values, each {self.item.describe()}{different}"

    def __call__(self, text: str) -> tuple:
        parts = [part.strip() for part in str(text).split(",")]
        if "" in parts or (self.count is not None and len(parts) != self.count):
            raise argparse.ArgumentTypeError(f"{text!r} is not {self.describe()}")
        try:
            values = tuple(self.item(part) for part in parts)
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{exc} (in {text!r})") from None
        if self.distinct and len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"{text!r} lists a value twice")
        return values


#: Shared ranges: sim or wall seconds, real-time factors, ROS domain ids, seeds, counts.
FINITE = Bounded(float)
SECONDS = Bounded(float, low=0.0, high=1e6)
POSITIVE_SECONDS = Bounded(float, low=0.0, high=1e6, strict=True)
REAL_TIME_FACTOR = Bounded(float, low=0.0, high=1e4, strict=True)
DOMAIN_ID = Bounded(int, low=0, high=232)
SEED = Bounded(int, low=0, high=2**31 - 1)
COUNT = Bounded(int, low=1, high=10**9)
PROBABILITY_BELOW_ONE = Bounded(float, low=0.0, high=1.0, strict_high=True)
#: Comma-separated lists: a reference (v_r, w_r), positive values (periods, costs, thresholds).
REFERENCE_PAIR = NumberList(FINITE, count=2)
POSITIVE_VALUES = NumberList(Bounded(float, low=0.0, high=1e6, strict=True), distinct=True)
#: Nodes of a grid along x1, x2, x3 (core.dp.reference_optimum.GridSpec checks n3 >= 3).
GRID_SHAPE = NumberList(Bounded(int, low=2, high=10**4), count=3)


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
