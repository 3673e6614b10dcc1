"""``selftrig far-field``: a grid far field beside a trained value network.

    selftrig far-field models/value_net_tradeoff.pt --name value_net_tradeoff_far

At each segment the network was trained at (a cost bank: at each of its sampling costs) the grid
optimum of the segment model is solved (core.dp.reference_optimum.solve, 20-60 s each) and stored
beside the network; a decision at a state outside the network's near region (``--near-region``,
within the box it was trained on) is then made on the grid of the transmitted reference's
segment (core.dp.far_field; README, "Far from the loop"). ``selftrig bank --far-field-grid`` does
the same for a bank it assembles.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from selftrig_ros.cli.options import GRID_SHAPE, Bounded, NumberList
from selftrig_ros.cli.train import output_network

#: ``--references``: (v_r, w_r) pairs separated by ``;``.
REFERENCE = NumberList(Bounded(float), count=2)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("far-field", help="add a grid far field to a trained value network",
                                   description=__doc__.split("\n\n")[0])
    parser.add_argument("model", type=Path, metavar="MODEL.pt", help="a trained single-S network or a cost bank")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: the models directory)")
    parser.add_argument("--name", required=True, help="file stem of the network with the far field and its card")
    parser.add_argument("--force", action="store_true", help="overwrite an existing network")
    add_far_field_arguments(parser, grid_default=(25, 25, 24))
    parser.set_defaults(func=run)


def add_far_field_arguments(parser: argparse.ArgumentParser, *, grid_default: tuple | None) -> None:
    """The far field's options (``selftrig far-field``, ``selftrig bank``); ``grid_default`` None
    = no far field unless ``--far-field-grid`` is given."""
    far = parser.add_argument_group("far field", "grid optima deciding beyond the value's near region")
    shown = "no far field; 25,25,24 is the shipped bank's" if grid_default is None else ",".join(map(str, grid_default))
    far.add_argument("--far-field-grid", type=GRID_SHAPE, default=grid_default, metavar="N1,N2,N3",
                     help=f"nodes of the far field's grid along x1, x2, x3 (default: {shown})")
    far.add_argument("--far-field-box", type=Bounded(float, low=0, strict=True), default=4.0, metavar="M",
                     help="half width of the grid's (x1, x2) box [m] (default 4)")
    far.add_argument("--far-field-position-scale", type=Bounded(float, low=0), default=0.3, metavar="M",
                     help="asinh position warp of the grid [m], 0 = uniform (default 0.3)")
    far.add_argument("--far-field-heading-scale", type=Bounded(float, low=0), default=2.0, metavar="A",
                     help="heading warp of the grid, 0 = uniform (default 2)")
    far.add_argument("--near-region", type=NumberList(Bounded(float, low=0, strict=True), count=2), default=(0.5, 1.6),
                     metavar="M,RAD", help="largest near region: position and heading half widths where the "
                     "fitted value decides (default 0.5,1.6; within the box it was trained on)")
    far.add_argument("--far-field-reference", type=REFERENCE, action="append", default=None, metavar="V,W",
                     help="a segment (v_r, w_r) to solve (repeatable; default: the training references)")


def with_far_field(network, card: dict, args: argparse.Namespace):
    """``network`` and ``card`` with the far field the arguments ask for (tqdm over the solves)."""
    from tqdm import tqdm

    from selftrig_ros.core.dp.far_field import add_far_field
    from selftrig_ros.core.dp.grid import GridSpec

    grid = GridSpec(shape=args.far_field_grid, half_width=args.far_field_box,
                    position_scale=args.far_field_position_scale, heading_scale=args.far_field_heading_scale)
    with tqdm(desc="far field", unit="grid") as bar:
        def progress(index: int, count: int, what: str) -> None:  # called before solve ``index``
            bar.total = count
            bar.update(index - bar.n)
            bar.set_postfix_str(what)

        result = add_far_field(network, card, grid=grid, region_cap=tuple(args.near_region),
                               references=args.far_field_reference, progress=progress)
        bar.update(bar.total - bar.n)
    return result


def summary(card: dict) -> str:
    """The card's far field: one line per solve."""
    record = (card.get("training") or {}).get("far_field") or {}
    lines = [f"far field on grid {tuple(record['grid']['shape'])} over {record['grid']['half_width']:g} m"]
    for entry in record.get("knots") or record.get("solves") or []:
        where = (f"S = {entry['sampling_cost']:g}, near region {tuple(entry['near_region'])}" if "sampling_cost" in entry
                 else f"reference {tuple(entry['reference'])}, near region {tuple(record['near_region'])}")
        lines.append(f"  {where}: {entry['backups']} backups, {'converged' if entry['converged'] else 'NOT converged'}, "
                     f"{entry['wall_time_s']:.1f} s")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from selftrig_ros.core.artifacts import load_checkpoint, save_checkpoint
    from selftrig_ros.core.models import limit_torch_threads

    limit_torch_threads()
    network_path = output_network(args.out, args.name, overwrite=args.force)
    network, card = load_checkpoint(args.model)
    network, card = with_far_field(network, card, args)
    save_checkpoint(network_path, network, card, overwrite=True)
    print(f"wrote {network_path} and {network_path.with_suffix('.json')}")
    print(summary(card))
    return 0
