"""A grid far field for a trained value: the segment models' grid optima beside the fitted values.

Where a fitted value errs by more than S along one interval the greedy rule collapses onto
tau_min, and no fit tried was right both near the loop and 2-3 m off it (README, "Far from the
loop"). :func:`add_far_field` solves the grid optimum (core.dp.reference_optimum.solve) of each
segment model the value was made for and stores it beside the value as ``grid_value`` members;
decisions outside the value's near region are then made on the grid
(core.dp.bellman.RegionalValue, built by core.dp.value_iteration.decision_value):

- a cost bank: one grid per knot S_k at the members' reference (``far_members``), each member's
  near region within the box it was trained on;
- any other single-S network: one grid per training reference at the card's S (a
  ``far_field`` approximator around the network).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Callable, Sequence

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.dp.approximators import (CostBankApproximator, CostBankSettings, FarFieldApproximator,
                                                FarFieldSettings, GridValueApproximator, GridValueSettings)
from selftrig_ros.core.dp.bellman import BellmanOperator
from selftrig_ros.core.dp.grid import GridSpec
from selftrig_ros.core.dp.reference_optimum import solve
from selftrig_ros.core.dp.value_iteration import jsonable
from selftrig_ros.core.errors import ModelFileError
from selftrig_ros.core.problem import build_tau_max, load_problem

Progress = Callable[[int, int, str], None]


def add_far_field(network, card: dict, *, grid: GridSpec, region_cap: tuple[float, float],
                  references: Sequence[Sequence[float]] | None = None,
                  progress: Progress | None = None) -> tuple[object, dict]:
    """``network`` with a grid far field, and its card.

    Parameters
    ----------
    network, card : an approximator as core.artifacts.load_checkpoint returns it (a cost bank,
        or a single-S network with the ``sampling_lower_bound`` or ``none`` baseline) and its
        model card; the grids are solved for the card's problem and tau_max.
    grid : the far field's grid (its box should hold the states the robot can be in: beyond it
        the grid clips).
    region_cap : (position [m], heading [rad]) half widths of the largest near region; the
        network decides inside the smaller of this and the widest box it was trained on
        (``sampling_boxes`` of its training record), the grid everywhere else.
    references : the segments (v_r, w_r) to solve; None = the training ones (a bank's members:
        one point with ``reference_spread`` 0; a network: its ``reference_points``).
    progress : called with (solve index, solve count, what) before each solve (the CLI's tqdm).

    Returns
    -------
    (approximator, card): the bank with ``far_members`` and ``near_regions``, or a ``far_field``
    approximator around the network; the card records the grid, the references, the regions and
    every solve (backups, residual, convergence, wall time) under ``training.far_field``.

    Raises
    ------
    ModelFileError
        A far field there already, references that cannot be told, another baseline, or a card
        whose tau_max is not the one its problem builds here.
    """
    if getattr(network, "has_far_field", False):
        raise ModelFileError(f"this {network.kind} has a far field already")
    problem = load_problem(card["problem"])
    tau_max = build_tau_max(problem)
    if jsonable(tau_max.describe()) != card["tau_max"]:
        raise ModelFileError(f"the card's tau_max {card['tau_max']!r} is not the one its problem builds here "
                             f"({jsonable(tau_max.describe())!r})")
    if isinstance(network, CostBankApproximator):
        return _bank_with_far_field(network, card, problem, tau_max, grid, region_cap, references, progress)
    return _network_with_far_field(network, card, problem, tau_max, grid, region_cap, references, progress)


def _bank_with_far_field(bank: CostBankApproximator, card: dict, problem: ProblemConfig, tau_max, grid: GridSpec,
                         region_cap, references, progress) -> tuple[CostBankApproximator, dict]:
    records = card["training"]["bank"]
    points = [list(point) for point in references] if references is not None else _members_reference(records)
    if len(points) != 1:
        raise ModelFileError(f"a cost bank's far field is solved at one reference (its members'), got {points!r}")
    far_members, regions, solves = [], [], []
    for index, (knot, record) in enumerate(zip(bank.settings.knots, records)):
        if progress is not None:
            progress(index, len(records), f"S = {knot:g}")
        member, solved = _solved_grid(_at_cost(problem, knot), tau_max, points[0], grid, bank.domain, floored=True)
        far_members.append(member)
        regions.append(_near_region(record, region_cap))
        solves.append({"sampling_cost": knot, "near_region": list(regions[-1]), **solved})
    settings = CostBankSettings(knots=bank.settings.knots, members=bank.settings.members,
                                far_members=tuple(member.config() for member in far_members),
                                near_regions=tuple(regions))
    record = {"references": points, "grid": dataclasses.asdict(grid), "region_cap": list(region_cap), "knots": solves}
    return (CostBankApproximator(settings, bank.domain, bank.members, far_members),
            _card_with(card, record, [entry["converged"] for entry in solves]))


def _network_with_far_field(network, card: dict, problem: ProblemConfig, tau_max, grid: GridSpec, region_cap,
                            references, progress) -> tuple[FarFieldApproximator, dict]:
    baseline = card.get("value_baseline", "none")
    if baseline not in ("sampling_lower_bound", "none") or (card.get("training") or {}).get("sampling_cost_range"):
        raise ModelFileError(f"a far field goes beside a single-S network (baseline sampling_lower_bound or none) or "
                             f"a cost bank, not a {network.kind} with baseline {baseline!r}")
    training = card.get("training") or {}
    points = [list(point) for point in (references if references is not None else training.get("reference_points") or [])]
    if not points:
        raise ModelFileError("the card names no training reference_points; pass the references to solve")
    grids, solves = [], []
    for index, point in enumerate(points):
        if progress is not None:
            progress(index, len(points), f"reference ({point[0]:g}, {point[1]:g})")
        member, solved = _solved_grid(problem, tau_max, point, grid, network.domain,
                                      floored=baseline == "sampling_lower_bound")
        grids.append(member)
        solves.append({"reference": point, **solved})
    region = _near_region(training, region_cap)
    settings = FarFieldSettings(near=network.config(), grids=tuple(member.config() for member in grids),
                                references=tuple(tuple(point) for point in points), near_region=region)
    record = {"references": points, "grid": dataclasses.asdict(grid), "region_cap": list(region_cap),
              "near_region": list(region), "solves": solves}
    return (FarFieldApproximator(settings, network.domain, network, grids),
            _card_with(card, record, [entry["converged"] for entry in solves]))


def _solved_grid(problem: ProblemConfig, tau_max, reference, grid: GridSpec, domain,
                 floored: bool) -> tuple[GridValueApproximator, dict]:
    """The grid optimum at one segment as a grid_value member (its excess over V_lb when
    ``floored``, the baseline of the values it stands beside), and the solve's record."""
    w_hat = np.asarray(reference, dtype=np.float64)
    solution = solve(problem, tau_max, w_hat, grid)
    floor = float(BellmanOperator(problem=problem, tau_max=tau_max).value_lower_bound(w_hat[None, :])[0]) if floored else 0.0
    member = GridValueApproximator(GridValueSettings(shape=grid.shape, half_width=grid.half_width,
                                                     position_scale=grid.position_scale,
                                                     heading_scale=grid.heading_scale), domain)
    member.set_values(solution.value_fn.values - floor)
    return member, {"backups": solution.iterations, "residual": solution.residual, "converged": solution.converged,
                    "wall_time_s": solution.wall_time}


def _card_with(card: dict, record: dict, converged: list[bool]) -> dict:
    card = json.loads(json.dumps(card))
    card.pop("approximator", None)  # the network's configuration: save_checkpoint writes the new one
    card.setdefault("training", {})["far_field"] = record
    card["converged"] = bool(card.get("converged")) and all(converged)
    return card


def _at_cost(problem: ProblemConfig, sampling_cost: float) -> ProblemConfig:
    return dataclasses.replace(problem, cost=dataclasses.replace(problem.cost, sampling_cost=float(sampling_cost)))


def _members_reference(records: list[dict]) -> list[list[float]]:
    """[the one (v_r, w_r)] every bank member was trained at, from their records."""
    points = [record.get("reference_points") or [] for record in records]
    one_point = len(points[0]) == 1 and all(point == points[0] for point in points)
    if not (one_point and all(record.get("reference_spread") == 0 for record in records)):
        raise ModelFileError("the far field needs the segment the members were trained at: their records do not "
                             "name one reference point with reference_spread 0; pass the reference explicitly")
    return [[float(value) for value in points[0][0]]]


def _near_region(training: dict, region_cap: tuple[float, float]) -> tuple[float, float]:
    """Where a value may decide: the cap, within the widest box it was trained on (if recorded)."""
    position, heading = (float(value) for value in region_cap)
    boxes = training.get("sampling_boxes") or []
    if boxes:
        position = min(position, max(float(box[1]) for box in boxes))
        heading = min(heading, max(float(box[2]) for box in boxes))
    return position, heading
