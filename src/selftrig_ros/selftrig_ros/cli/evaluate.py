"""``selftrig evaluate``: Monte-Carlo comparison of triggering policies on the case study (no ROS).

Runs core.evaluation.evaluate on common random numbers and prints the per-policy table; with
``--json FILE`` also writes the full report (summaries, paired differences, per-episode values;
an existing file is overwritten, missing parent directories are created).

Policies: ``adp`` (needs a trained value function: ``--model``, default models/value_net.pt; when
the default file does not exist the policy is skipped with a note), ``tau_max``, ``periodic`` (one
policy per ``--periods`` entry, named ``periodic_<period>``), ``event`` and ``rollout`` (needs the
model too; slow). The periodic policy with the fewest transmissions that still transmits no
less than ADP is the paper's "no fewer transmissions" comparison, printed below the table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from selftrig_ros.cli.options import add_problem_arguments, problem_from_args
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.paths import VALUE_NET_FILE

DEFAULT_POLICIES = "adp,tau_max,periodic,event"
DEFAULT_PERIODS = "0.1,0.2,0.3,0.5"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("evaluate", help="Monte-Carlo evaluation of triggering policies (no ROS)")
    # Values are parsed in run() so that a bad value is a one-line error (exit 2), like every
    # other user error of the dispatcher, instead of argparse's usage block.
    parser.add_argument("--episodes", default="200", metavar="N", help="episodes per policy (default 200)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the report as JSON")
    parser.add_argument("--policies", default=DEFAULT_POLICIES, metavar="LIST",
                        help=f"comma-separated policy names (default {DEFAULT_POLICIES})")
    parser.add_argument("--periods", default=DEFAULT_PERIODS, metavar="LIST",
                        help=f"periods [s] of the periodic policies (default {DEFAULT_PERIODS})")
    parser.add_argument("--initial", default="case", metavar="MODE", help="initial error: case | random (default case)")
    parser.add_argument("--horizon", default=None, metavar="S", help="episode length [s] (default 12)")
    parser.add_argument("--long-horizon", action="store_true",
                        help="run 60 s episodes (approximates the infinite-horizon cost; see the tail estimate)")
    parser.add_argument("--model", type=Path, default=None, metavar="PATH",
                        help=f"value function checkpoint for adp/rollout (default <models>/{VALUE_NET_FILE})")
    parser.add_argument("--seed", default="0", metavar="N", help="base seed (default 0)")
    parser.add_argument("--drop", default="0", metavar="P", help="transmission loss probability in [0, 1) (default 0)")
    parser.add_argument("--particles", default=None, metavar="N", help="particle count of the filter (default 1000)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def _integer(option: str, text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"{option} must be an integer, got {text!r}") from None
    if value < minimum:
        raise ConfigError(f"{option} must be >= {minimum}, got {value}")
    return value


def _number(option: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{option} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise ConfigError(f"{option} must be finite, got {text!r}")
    return value


def _policy_names(text: str) -> list[str]:
    from selftrig_ros.core.policies import POLICY_NAMES

    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise ConfigError("--policies is empty")
    unknown = [name for name in names if name not in POLICY_NAMES]
    if unknown:
        raise ConfigError(f"unknown policy {unknown[0]!r} in --policies; choose from {', '.join(POLICY_NAMES)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--policies lists a policy twice: {text!r}")
    return names


def _periods(text: str) -> list[float]:
    periods = [_number("--periods", item.strip()) for item in text.split(",") if item.strip()]
    if not periods:
        raise ConfigError("--periods is empty")
    if len(set(periods)) != len(periods):
        raise ConfigError(f"--periods lists a period twice: {text!r}")
    return periods


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.core.evaluation import INITIAL_MODES, evaluate
    from selftrig_ros.core.models import load_value_network_if_present
    from selftrig_ros.core.particle_filter import FilterSettings
    from selftrig_ros.core.policies import make_policy
    from selftrig_ros.core.problem import build_tau_max
    from selftrig_ros.core.simulation import EpisodeConfig

    episodes = _integer("--episodes", args.episodes, 1)
    seed = _integer("--seed", args.seed, 0)
    drop = _number("--drop", args.drop)
    if not 0.0 <= drop < 1.0:
        raise ConfigError(f"--drop must lie in [0, 1), got {args.drop!r}")
    if args.initial not in INITIAL_MODES:
        raise ConfigError(f"--initial must be one of {', '.join(INITIAL_MODES)}, got {args.initial!r}")
    if args.horizon is not None and args.long_horizon:
        raise ConfigError("give --horizon S or --long-horizon, not both")
    names = _policy_names(args.policies)
    periods = _periods(args.periods) if "periodic" in names else []
    problem = problem_from_args(args)

    config_options = {"drop_probability": drop}
    if args.horizon is not None:
        config_options["horizon"] = _number("--horizon", args.horizon)
    if args.particles is not None:
        config_options["filter"] = FilterSettings(n_particles=_integer("--particles", args.particles, 2))
    config = EpisodeConfig(**config_options)
    tau_max = build_tau_max(problem)

    value_fn, skipped = None, None
    if {"adp", "rollout"} & set(names):
        value, where = load_value_network_if_present(args.model, problem, tau_max)
        value_fn = None if value is None else value.predict
        if value_fn is None:
            skipped = where
            names = [name for name in names if name not in ("adp", "rollout")]
            if not names:
                raise ConfigError(f"no policy left to evaluate: {where}")
    policies = {}
    for name in names:
        if name == "periodic":
            for period in periods:
                policies[f"periodic_{period:g}"] = make_policy("periodic", problem=problem, tau_max=tau_max, period=period)
        else:
            policies[name] = make_policy(name, problem=problem, tau_max=tau_max, value_fn=value_fn,
                                         rng=np.random.default_rng(seed))
    if skipped is not None:
        # Only after every argument was accepted, so that an error stays the only line.
        print(f"note: skipping adp/rollout: {skipped}", file=sys.stderr)

    report = evaluate(problem=problem, policies=policies, config=config, episodes=episodes, seed=seed,
                      progress=not args.no_progress and sys.stderr.isatty(), initial=args.initial,
                      long_horizon=args.long_horizon)
    print(report.format_table())
    if args.json is not None:
        document = report.to_dict()
        document["tau_max"] = tau_max.describe()
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(document, indent=2, allow_nan=False, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0
