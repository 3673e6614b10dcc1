"""``selftrig figures --out DIR``: the paper's Fig. 3 and Fig. 4 and a filter figure, from one simulated case study.

Simulates the case study (core.evaluation.simulation, seed ``--seed``) with the ADP policy on the value
network ``--model`` (default <models>/value_net.pt) and writes

- ``fig3_value.png``: V over (x1, x2) at x3 = 0 for w_p = (1, 1) (plots.plot_value_surface);
- ``fig4_triggering.png``: ||(x, e)||, tau_i under tau_max, detail window (plots.plot_triggering);
- ``filter_estimate.png``: filter estimate vs truth with the measurements (plots.plot_filter).

When the default model file does not exist, the episode runs the tau_max policy instead and
Fig. 3 is skipped (there is no value function to draw), each with a printed note. An explicit
``--model`` that is missing or was trained for another problem is an error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selftrig_ros.cli.options import SECONDS, SEED, add_problem_arguments, problem_from_args
from selftrig_ros.core.paths import VALUE_NET_FILE

DEFAULT_DETAIL = (8.0, 11.0)  # the second reference switch (8.8 s) and the response to it


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("figures", help="write the paper's Fig. 3 / Fig. 4 and a filter figure as PNGs")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created if missing)")
    parser.add_argument("--model", type=Path, default=None, metavar="PATH",
                        help=f"value network checkpoint (default <models>/{VALUE_NET_FILE})")
    parser.add_argument("--seed", type=SEED, default=0, metavar="N", help="episode seed (default 0)")
    parser.add_argument("--detail", type=SECONDS, nargs=2, default=DEFAULT_DETAIL, metavar=("T0", "T1"),
                        help=f"window [s] of Fig. 4(c) (default {DEFAULT_DETAIL[0]:g} {DEFAULT_DETAIL[1]:g})")
    add_problem_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from selftrig_ros import plots
    from selftrig_ros.core.models import load_value_network_if_present
    from selftrig_ros.core.policies import make_policy
    from selftrig_ros.core.problem import build_tau_max
    from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode

    problem = problem_from_args(args)
    tau_max = build_tau_max(problem)
    value, where = load_value_network_if_present(args.model, problem, tau_max)
    value_fn = None if value is None else value.predict
    if value_fn is None:
        print(f"note: {where}; simulating the tau_max policy instead and skipping fig3_value.png", file=sys.stderr)
        policy = make_policy("tau_max", problem=problem, tau_max=tau_max)
    else:
        policy = make_policy("adp", problem=problem, tau_max=tau_max, value_fn=value_fn)
    episode = simulate_episode(problem=problem, policy=policy, config=EpisodeConfig(), seed=args.seed)

    written = []
    if value_fn is not None:
        written.append(plots.plot_value_surface(value_fn, w_hat=(1.0, 1.0), extent=70.0, path=args.out / "fig3_value.png"))
    title = (f"Fig. 4: {policy.name} policy on the case study (seed {args.seed}): "
             f"{episode.cost.transmissions} transmissions, J = {episode.cost.discounted_cost:.1f}")
    written.append(plots.plot_triggering(episode, path=args.out / "fig4_triggering.png", detail=tuple(args.detail),
                                         title=title))
    written.append(plots.plot_filter(episode, path=args.out / "filter_estimate.png"))
    for path in written:
        print(f"wrote {path}")
    return 0
