"""`selftrig decide X1 X2 X3 --ref V W`: one triggering decision with the value network."""

from __future__ import annotations

import argparse
from pathlib import Path

from selftrig_ros.cli.options import FINITE, add_problem_arguments, problem_from_args
from selftrig_ros.core.paths import VALUE_NET_FILE


def register(subparsers) -> None:
    parser = subparsers.add_parser("decide", help="tau_max, tau* and Q(tau*) for one state",
                                   description="One ADP decision: the interval until the next transmission.")
    # One metavar: argparse cannot format a tuple metavar of a positional (`--help` crashed).
    parser.add_argument("state", nargs=3, type=FINITE, metavar="X", help="tracking error X1 X2 X3 [m, m, rad]")
    parser.add_argument("--ref", nargs=2, type=FINITE, required=True, metavar=("V", "W"),
                        help="transmitted reference velocity (v_r [m/s], w_r [rad/s])")
    parser.add_argument("--model", type=Path, default=None, help=f"value network (default: models/{VALUE_NET_FILE})")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from selftrig_ros.core.models import load_value_network
    from selftrig_ros.core.policies import AdpPolicy
    from selftrig_ros.core.problem import build_tau_max

    from selftrig_ros.core.errors import ConfigError

    problem = problem_from_args(args)
    # Outside C_x the network is an extrapolation and the flow overflows: refuse, do not clip silently.
    # (Non-finite values are refused while parsing: cli.options.FINITE.)
    bound = problem.domain.x_half_width
    for name, value in zip(("X1", "X2"), args.state[:2]):
        if abs(value) > bound:
            raise ConfigError(f"{name} = {value!r} is outside the problem's domain C_x (|x1|, |x2| <= {bound:g} m)")
    tau_max = build_tau_max(problem)
    value, _ = load_value_network(args.model, problem, tau_max)
    policy = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict)
    decision = policy.decide(np.asarray(args.state), np.asarray(args.ref))
    print(f"tau_max   = {decision.tau_max:.4f} s")
    print(f"tau*      = {decision.tau:.4f} s  ({decision.tau / decision.tau_max:.2f} tau_max)")
    print(f"Q(tau*)   = {decision.expected_cost:.3f}")
    print(f"u = (v, w) = ({decision.u[0]:.4f} m/s, {decision.u[1]:.4f} rad/s)")
    return 0
