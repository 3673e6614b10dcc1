"""``selftrig bank``: one value network for a range of sampling costs, from networks trained at one S each.

    selftrig train --config tradeoff --training tradeoff_segment --set cost.sampling_cost=0.01 --name member_0.01
    ...
    selftrig bank member_*.pt --name value_net_tradeoff_s

The bank (core.dp.approximators.cost_bank) answers for every S between its lowest and highest
member, blending neighbouring members' values linearly in log S; the trigger controller's
``sampling_cost`` parameter and ``selftrig pareto`` accept any S in that range.

``--far-field-grid 25,25,24`` adds a far field: at each member's S the grid optimum of the
segment model the members were trained at (core.dp.reference_optimum.solve, 20-60 s per S),
deciding wherever the state is outside the member's near region (``--near-region``, within the
box the member was trained on). README, "Far from the loop".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selftrig_ros.cli.options import GRID_SHAPE, Bounded, NumberList
from selftrig_ros.cli.train import check_writable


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
    far = parser.add_argument_group("far field", "grid optima deciding beyond the members' near regions")
    far.add_argument("--far-field-grid", type=GRID_SHAPE, default=None, metavar="N1,N2,N3",
                     help="nodes of the far field's grid along x1, x2, x3 (default: no far field; 25,25,24 is the "
                          "shipped bank's)")
    far.add_argument("--far-field-box", type=Bounded(float, low=0, strict=True), default=4.0, metavar="M",
                     help="half width of the grid's (x1, x2) box [m] (default 4)")
    far.add_argument("--far-field-position-scale", type=Bounded(float, low=0), default=0.3, metavar="M",
                     help="asinh position warp of the grid [m], 0 = uniform (default 0.3)")
    far.add_argument("--far-field-heading-scale", type=Bounded(float, low=0), default=2.0, metavar="A",
                     help="heading warp of the grid, 0 = uniform (default 2)")
    far.add_argument("--near-region", type=NumberList(Bounded(float, low=0, strict=True), count=2), default=(0.5, 1.6),
                     metavar="M,RAD", help="largest near region: position and heading half widths where the "
                     "members decide (default 0.5,1.6; each member's is within the box it was trained on)")
    far.add_argument("--far-field-reference", type=NumberList(Bounded(float), count=2), default=None, metavar="V,W",
                     help="the segment (v_r, w_r) of the grids (default: the one the members were trained at)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.models import assemble_cost_bank, limit_torch_threads
    from selftrig_ros.core.paths import default_models_dir

    limit_torch_threads()
    out = args.out or default_models_dir()
    network = out / f"{args.name}.pt"
    if network.exists() and not args.force:
        raise FileExistsError(f"{network} exists; pass --force to overwrite it")
    check_writable(out)
    bank, card = assemble_cost_bank(args.members)
    if args.far_field_grid is not None:
        bank, card = _with_far_field(bank, card, args)
    save_checkpoint(network, bank, card, overwrite=True)
    print(f"wrote {network} and {network.with_suffix('.json')}")
    print(json.dumps({"sampling_cost_range": card["training"]["sampling_cost_range"],
                      "members": [(m["sampling_cost"], m["network"]) for m in card["training"]["bank"]],
                      "converged": card["converged"],
                      "far_field": [(k["sampling_cost"], k["near_region"], k["backups"], round(k["wall_time_s"], 1))
                                    for k in (card["training"].get("far_field") or {}).get("knots", [])]}, indent=2))
    return 0


def _with_far_field(bank, card, args: argparse.Namespace):
    from tqdm import tqdm

    from selftrig_ros.core.dp.grid import GridSpec
    from selftrig_ros.core.models import add_far_field

    grid = GridSpec(shape=args.far_field_grid, half_width=args.far_field_box,
                    position_scale=args.far_field_position_scale, heading_scale=args.far_field_heading_scale)
    with tqdm(total=len(bank.settings.knots), desc="far field", unit="S") as bar:
        def progress(index: int, count: int, cost: float) -> None:  # called before the solve at knot ``index``
            bar.update(index - bar.n)
            bar.set_postfix_str(f"S = {cost:g}")

        result = add_far_field(bank, card, grid=grid, region_cap=tuple(args.near_region),
                               reference=args.far_field_reference, progress=progress)
        bar.update(bar.total - bar.n)
    return result
