"""``selftrig evaluate``: Monte-Carlo comparison of triggering policies on the case study (no ROS).

Runs core.evaluation.monte_carlo.evaluate on common random numbers and prints the per-policy table; with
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
import sys
from pathlib import Path

import numpy as np

from selftrig_ros.cli.options import (COUNT, POSITIVE_SECONDS, POSITIVE_VALUES, PROBABILITY_BELOW_ONE, REFERENCE_PAIR,
                                      SEED, Bounded, add_problem_arguments, problem_from_args)
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.paths import VALUE_NET_FILE

DEFAULT_POLICIES = "adp,tau_max,periodic,event"
DEFAULT_PERIODS = "0.1,0.2,0.3,0.5"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("evaluate", help="Monte-Carlo evaluation of triggering policies (no ROS)")
    parser.add_argument("--episodes", type=COUNT, default=200, metavar="N", help="episodes per policy (default 200)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the report as JSON")
    parser.add_argument("--policies", default=DEFAULT_POLICIES, metavar="LIST",
                        help=f"comma-separated policy names (default {DEFAULT_POLICIES})")
    parser.add_argument("--periods", type=POSITIVE_VALUES, default=DEFAULT_PERIODS, metavar="LIST",
                        help=f"periods [s] of the periodic policies (default {DEFAULT_PERIODS})")
    parser.add_argument("--initial", default="case", metavar="MODE", help="initial error: case | random (default case)")
    parser.add_argument("--horizon", type=POSITIVE_SECONDS, default=None, metavar="S",
                        help="episode length [s] (default 12)")
    parser.add_argument("--long-horizon", action="store_true",
                        help="run 60 s episodes (approximates the infinite-horizon cost; see the tail estimate)")
    parser.add_argument("--model", type=Path, default=None, metavar="PATH",
                        help=f"value function checkpoint for adp/rollout (default <models>/{VALUE_NET_FILE})")
    parser.add_argument("--seed", type=SEED, default=0, metavar="N", help="base seed (default 0)")
    parser.add_argument("--drop", type=PROBABILITY_BELOW_ONE, default=0.0, metavar="P",
                        help="transmission loss probability in [0, 1) (default 0)")
    parser.add_argument("--particles", type=Bounded(int, low=2, high=10**7), default=None, metavar="N",
                        help="particle count of the filter (default 1000)")
    parser.add_argument("--reference", type=REFERENCE_PAIR, default=None, metavar="V,W",
                        help="a constant nominal reference (v_r [m/s], w_r [rad/s]) instead of the case study's "
                             "schedule (1, 1) -> (0.6, 0.15) at 1.83 s -> (2, 2) at 8.8 s; its disturbance stays")
    parser.add_argument("--transmit-at-reference-changes", action="store_true",
                        help="the controller also transmits at each switch of the reference schedule, as with a "
                             "planner that announces its changes (not the paper's scheme)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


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


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.core.evaluation.monte_carlo import INITIAL_MODES, evaluate
    from selftrig_ros.core.models import load_value_network_if_present
    from selftrig_ros.core.estimation.particle_filter import FilterSettings
    from selftrig_ros.core.policies import make_policy
    from selftrig_ros.core.problem import build_tau_max
    from selftrig_ros.core.dynamics.reference import ReferenceSchedule
    from selftrig_ros.core.evaluation.simulation import EpisodeConfig

    if args.initial not in INITIAL_MODES:
        raise ConfigError(f"--initial must be one of {', '.join(INITIAL_MODES)}, got {args.initial!r}")
    if args.horizon is not None and args.long_horizon:
        raise ConfigError("give --horizon S or --long-horizon, not both")
    names = _policy_names(args.policies)
    periods = args.periods if "periodic" in names else ()
    problem = problem_from_args(args)

    config_options = {"drop_probability": args.drop, "transmit_at_reference_changes": args.transmit_at_reference_changes}
    if args.horizon is not None:
        config_options["horizon"] = args.horizon
    if args.particles is not None:
        config_options["filter"] = FilterSettings(n_particles=args.particles)
    if args.reference is not None:
        config_options["schedule"] = ReferenceSchedule.constant(*args.reference)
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
                                         rng=np.random.default_rng(args.seed))
    if skipped is not None:
        # Only after every argument was accepted, so that an error stays the only line.
        print(f"note: skipping adp/rollout: {skipped}", file=sys.stderr)

    progress = None
    if not args.no_progress and sys.stderr.isatty():
        from tqdm import tqdm

        def progress(indices):
            return tqdm(indices, desc="episodes", unit="ep", leave=False)
    report = evaluate(problem=problem, policies=policies, config=config, episodes=args.episodes, seed=args.seed,
                      progress=progress, initial=args.initial,
                      long_horizon=args.long_horizon)
    print(report.format_table())
    if args.json is not None:
        document = report.to_dict()
        document["tau_max"] = tau_max.describe()
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(document, indent=2, allow_nan=False, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0
