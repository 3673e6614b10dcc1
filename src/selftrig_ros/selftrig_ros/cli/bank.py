"""``selftrig bank``: one value network for a range of sampling costs, from networks trained at one S each.

    selftrig train --config tradeoff --training tradeoff_segment --set cost.sampling_cost=0.01 --name member_0.01
    ...
    selftrig bank member_*.pt --name value_net_tradeoff_s

The bank (core.dp.approximators.cost_bank) answers for every S between its lowest and highest
member, blending neighbouring members' values linearly in log S; the trigger controller's
``sampling_cost`` parameter and ``selftrig pareto`` accept any S in that range.

``--far-field-grid 25,25,24`` adds a far field: at each member's S the grid optimum of the
segment model the members were trained at (core.dp.reference_optimum.solve, 5-25 s per S),
deciding wherever the state is outside the member's near region (``--near-region``, within the
box the member was trained on; ``selftrig far-field``, core.dp.far_field). README, "Far from
the loop".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selftrig_ros.cli.far_field import add_far_field_arguments, summary, with_far_field
from selftrig_ros.cli.train import output_network


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bank", help="assemble single-S value networks into one for a range of S",
                                   description=__doc__.split("\n\n")[0])
    parser.add_argument("members", nargs="+", type=Path, metavar="MEMBER.pt",
                        help="two or more value networks of one problem and tau_max, each trained for its own "
                             "cost.sampling_cost")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: the models directory)")
    parser.add_argument("--name", default="value_net_tradeoff_s", help="file stem of the bank and its card "
                        "(default: value_net_tradeoff_s)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing network")
    add_far_field_arguments(parser, grid_default=None)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.models import assemble_cost_bank, limit_torch_threads

    limit_torch_threads()
    network = output_network(args.out, args.name, overwrite=args.force)
    bank, card = assemble_cost_bank(args.members)
    if args.far_field_grid is not None:
        bank, card = with_far_field(bank, card, args)
    save_checkpoint(network, bank, card, overwrite=True)
    print(f"wrote {network} and {network.with_suffix('.json')}")
    print(json.dumps({"sampling_cost_range": card["training"]["sampling_cost_range"],
                      "members": [(m["sampling_cost"], m["network"]) for m in card["training"]["bank"]],
                      "converged": card["converged"]}, indent=2))
    if args.far_field_grid is not None:
        print(summary(card))
    return 0

