"""A cost bank's grid far field: grid values in a model file, and decisions that use one piece each.

Checked against the pieces themselves: the grid_value approximator is the solver's interpolation
of the same nodes; a RegionalValue's Q at a state is the Q of the piece of that state's region
alone (never a mixture along one curve); a bank with a far field survives the model file and
decides like its pieces, on their compiled kernels as in numpy; add_far_field stores each
knot's solved grid as its excess over S V_lb1."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from selftrig_ros.core.artifacts import save_checkpoint
from selftrig_ros.core.dp.approximators import CostBankApproximator, GridValueApproximator, make_approximator
from selftrig_ros.core.dp.bellman import BellmanOperator, FlooredValue, RegionalValue
from selftrig_ros.core.dp.grid import GridSpec, GridValueFunction
from selftrig_ros.core.dp.reference_optimum import solve
from selftrig_ros.core.dp.value_iteration import SamplingCostConditionedValue, expected_card
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.dp.far_field import add_far_field
from selftrig_ros.core.models import assemble_cost_bank, load_value_network
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem

torch.set_num_threads(1)
PROBLEM = load_problem("paper", ["tau_max=constant:0.4"])
TAU_MAX = build_tau_max(PROBLEM)
DOMAIN = PROBLEM.domain
SMALL_GRID = GridSpec(shape=(7, 7, 8), half_width=3.0, position_scale=0.5, heading_scale=1.0)
REFERENCE = np.array([1.0, 1.0])
NEAR = np.array([[0.1, -0.2, 0.3], [0.0, 0.45, -1.0]])  # inside the region (0.5 m, 1.2 rad)
FAR = np.array([[0.0, 2.0, 0.0], [3.0, 0.0, 0.0], [0.2, 0.1, 2.5]])


def at_cost(sampling_cost: float):
    return dataclasses.replace(PROBLEM, cost=dataclasses.replace(PROBLEM.cost, sampling_cost=sampling_cost))


def features(states: np.ndarray) -> np.ndarray:
    return np.c_[states, np.tile(REFERENCE, (states.shape[0], 1))]


def polynomial_member(scale: float):
    """A bowl a x^T x in the polynomial basis: a smooth member whose decisions differ from the grid's."""
    member = make_approximator({"kind": "polynomial", "degree": 2}, domain=DOMAIN, rng=np.random.default_rng(0))
    rows = np.random.default_rng(1).uniform([-1, -1, -1.5, 1, 1], [1, 1, 1.5, 1, 1], (200, 5))
    member.fit_step(rows, scale * (rows[:, 0] ** 2 + rows[:, 1] ** 2 + 2 * (1 - np.cos(rows[:, 2]))))
    return member


def saved_member(tmp_path, sampling_cost: float, scale: float, boxes=((0.5, 0.3, 0.3), (0.5, 0.8, 1.2))):
    path = tmp_path / f"member_{sampling_cost:g}.pt"
    training = {"sampling_boxes": [list(box) for box in boxes], "reference_points": [REFERENCE.tolist()],
                "reference_spread": 0.0}
    card = expected_card(at_cost(sampling_cost), TAU_MAX) | {"value_baseline": "sampling_lower_bound", "steps": 4,
                                                              "converged": True, "wall_time_s": 1.0,
                                                              "training": training}
    save_checkpoint(path, polynomial_member(scale), card, overwrite=True)
    return path


@pytest.fixture(scope="module")
def bank_with_far_field(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("far_field")
    bank, card = assemble_cost_bank([saved_member(tmp_path, 0.1, 1.0),
                                     saved_member(tmp_path, 1.0, 3.0, boxes=((1.0, 0.4, 0.4),))])
    seen = []
    bank, card = add_far_field(bank, card, grid=SMALL_GRID, region_cap=(0.5, 1.2),
                               progress=lambda index, count, cost: seen.append((index, count, cost)))
    assert seen == [(0, 2, "S = 0.1"), (1, 2, "S = 1")]
    path = tmp_path / "bank.pt"
    save_checkpoint(path, bank, card)
    return path, bank, card


def test_a_grid_value_is_the_solvers_interpolation_of_its_nodes():
    nodes = np.random.default_rng(2).normal(size=SMALL_GRID.size)
    member = make_approximator({"kind": "grid_value", "shape": [7, 7, 8], "half_width": 3.0, "position_scale": 0.5,
                                "heading_scale": 1.0}, domain=DOMAIN, rng=np.random.default_rng(0))
    assert isinstance(member, GridValueApproximator)
    member.set_values(nodes)
    rows = np.random.default_rng(3).uniform([-4, -4, -np.pi, 0.5, 0.5], [4, 4, np.pi, 2, 2], (50, 5))
    np.testing.assert_array_equal(member.predict(rows), GridValueFunction(SMALL_GRID, nodes)(rows))
    copy = make_approximator(member.config(), domain=DOMAIN, rng=np.random.default_rng(0))
    copy.load_state_dict(member.state_dict())
    np.testing.assert_array_equal(copy.predict(rows), member.predict(rows))
    # The compiled twin (core.dp.kernels.GRID), on the nodes' headings and the wrap's edges too.
    headings = np.r_[SMALL_GRID.axes()[2], -np.pi, np.nextafter(-np.pi, 0.0), 7.0, -7.0]
    edges = np.c_[np.resize([3.0, -3.0, 5.0, 0.1], headings.size), np.resize([-3.0, 0.2, -9.0], headings.size), headings]
    states = np.r_[rows[:, :3], edges]
    np.testing.assert_allclose(member.at_reference(REFERENCE)(states), member.predict(features(states)),
                               rtol=0, atol=1e-12 * np.abs(nodes).max())
    with pytest.raises(ConfigError, match="not fitted"):
        member.fit_step(rows, np.ones(50))
    with pytest.raises(ModelFileError, match="shape"):
        member.load_state_dict({"values": torch.zeros(3, dtype=torch.float64)})
    with pytest.raises(ConfigError, match="grid shape"):
        make_approximator({"kind": "grid_value", "shape": [7, 7, 2]}, domain=DOMAIN, rng=np.random.default_rng(0))


@pytest.mark.parametrize("extra, needle", [
    ({"far_members": [{"kind": "grid_value"}] * 2}, "one far member and one near region per knot"),
    ({"far_members": [{"kind": "mlp"}] * 2, "near_regions": [[0.5, 1.0]] * 2}, "grid_value"),
    ({"far_members": [{"kind": "grid_value"}] * 2, "near_regions": [[0.5, 1.0], [0.0, 1.0]]}, "position half width"),
    ({"far_members": [{"kind": "grid_value"}] * 2, "near_regions": [[0.5, 1.0], "wide"]}, "near region must be"),
])
def test_bad_far_fields_are_refused_by_name(extra, needle):
    config = {"kind": "cost_bank", "knots": [0.1, 1.0], "members": [{"kind": "polynomial"}] * 2, **extra}
    with pytest.raises(ConfigError, match=needle):
        make_approximator(config, domain=DOMAIN, rng=np.random.default_rng(0))


def test_each_decision_state_is_answered_by_the_piece_of_its_region_alone():
    problem = at_cost(0.1)
    operator = BellmanOperator(problem=problem, tau_max=TAU_MAX)
    near = FlooredValue(lambda f: f[:, 0] ** 2 + f[:, 1] ** 2, problem=problem, tau_max=TAU_MAX)
    far = FlooredValue(lambda f: 5.0 + np.abs(f[:, 1]), problem=problem, tau_max=TAU_MAX)
    regional = RegionalValue(near, far, (0.5, 1.2))
    edge = np.array([[0.48, 0.0, 0.0], [0.0, -0.48, 1.15], [0.52, 0.0, 0.0], [0.0, 0.0, 1.25]])  # on the edge
    states = np.r_[NEAR, FAR, edge]
    w_hat = np.tile(REFERENCE, (len(states), 1))
    taus = np.tile(np.linspace(0.05, 0.4, 5), (len(states), 1))
    q, _ = operator.q_values(states, w_hat, taus, regional)
    inside = regional.inside(states)
    assert inside.tolist() == [True, True, False, False, False, True, True, False, False]
    pointwise, _ = operator.q_values(states, w_hat, taus, lambda f: regional(f))  # each successor its own piece
    assert (np.abs(pointwise - q)[-2:] > 1e-3).any(axis=1).all()  # the outer two move into the region
    np.testing.assert_array_equal(q[inside], operator.q_values(states[inside], w_hat[inside], taus[inside], near)[0])
    np.testing.assert_array_equal(q[~inside], operator.q_values(states[~inside], w_hat[~inside], taus[~inside], far)[0])
    # Called on rows, it is the piece of each row's own state (a successor leaving the region
    # inside one Q curve still counts on the decision state's piece, above).
    pieces = np.where(inside, near(features(states)), far(features(states)))
    np.testing.assert_array_equal(regional(features(states)), pieces)


def test_add_far_field_stores_each_knots_solved_grid_as_its_excess(bank_with_far_field):
    _, bank, card = bank_with_far_field
    assert isinstance(bank, CostBankApproximator) and bank.has_far_field
    # The cap (0.5 m, 1.2 rad), within each member's widest training box: (0.8, 1.2) and (0.4, 0.4).
    assert bank.settings.near_regions == ((0.5, 1.2), (0.4, 0.4))
    np.testing.assert_array_equal(bank.near_region(0.3), [0.4, 0.4])  # between two knots: the smaller
    record = card["training"]["far_field"]
    assert record["references"] == [[1.0, 1.0]] and [k["sampling_cost"] for k in record["knots"]] == [0.1, 1.0]
    for knot, far_member in zip((0.1, 1.0), bank.far_members):
        solution = solve(at_cost(knot), TAU_MAX, REFERENCE, SMALL_GRID)
        floor = BellmanOperator(problem=at_cost(knot), tau_max=TAU_MAX).value_lower_bound(REFERENCE[None, :])[0]
        nodes = features(SMALL_GRID.nodes()[::37])
        np.testing.assert_allclose(far_member.predict(nodes) + floor, solution.value_fn(nodes), rtol=1e-12)
    with pytest.raises(ModelFileError, match="far field already"):
        add_far_field(bank, card, grid=SMALL_GRID, region_cap=(0.5, 1.2))


def test_a_bank_with_a_far_field_loads_and_decides_on_its_pieces(bank_with_far_field):
    path, bank, _ = bank_with_far_field
    loaded, _ = load_value_network(path, at_cost(0.1), TAU_MAX)
    assert isinstance(loaded, SamplingCostConditionedValue) and isinstance(loaded.predict, RegionalValue)
    states = np.r_[NEAR, FAR]
    near = bank.near_field().predict(np.c_[features(states), np.full(len(states), 0.1)])
    far = bank.far_field().predict(np.c_[features(states), np.full(len(states), 0.1)])
    floor = loaded.predict.near.lower_bound(REFERENCE[None, :])[0]
    np.testing.assert_allclose(loaded.predict(features(states)), floor + np.r_[near[:2], far[2:]], rtol=1e-12)
    policy = AdpPolicy(problem=at_cost(0.1), tau_max=TAU_MAX, value_fn=loaded.predict)
    assert policy.compiled  # the members' kernel near the loop, the grids' beyond
    batch, _, _ = policy.intervals(states, np.tile(REFERENCE, (len(states), 1)))
    decisions = [policy.decide(state, REFERENCE) for state in states]
    np.testing.assert_allclose([d.tau for d in decisions], batch, rtol=1e-9, atol=1e-12)
    assert [d.info.get("far_field", False) for d in decisions] == [False, False, True, True, True]
    alone = AdpPolicy(problem=at_cost(0.1), tau_max=TAU_MAX, value_fn=loaded.predict.far)
    np.testing.assert_array_equal(batch[2:], alone.intervals(FAR, np.tile(REFERENCE, (3, 1)))[0])
    with pytest.raises(ModelFileError, match="far field"):
        assemble_cost_bank([path, path])


def test_the_far_field_needs_one_training_reference(tmp_path):
    first = saved_member(tmp_path, 0.1, 1.0)
    (tmp_path / "spread").mkdir()
    second = tmp_path / "spread" / "member.pt"
    card = expected_card(at_cost(1.0), TAU_MAX) | {"value_baseline": "sampling_lower_bound", "training": {
        "reference_points": [[1.0, 1.0]], "reference_spread": 0.3}}
    save_checkpoint(second, polynomial_member(1.0), card)
    bank, card = assemble_cost_bank([first, second])
    with pytest.raises(ModelFileError, match="one reference point"):
        add_far_field(bank, card, grid=SMALL_GRID, region_cap=(0.5, 1.2))


def test_selftrig_bank_adds_the_far_field_it_is_asked_for(tmp_path, capsys):
    from selftrig_ros.cli import main

    paths = [str(saved_member(tmp_path, 0.1, 1.0)), str(saved_member(tmp_path, 1.0, 3.0))]
    assert main(["bank", *paths, "--far-field-grid", "7,7,8", "--far-field-box", "3", "--far-field-position-scale",
                 "0.5", "--far-field-heading-scale", "1", "--near-region", "0.4,1.0", "--out", str(tmp_path),
                 "--name", "bank"]) == 0
    assert "wrote" in capsys.readouterr().out
    loaded, card = load_value_network(tmp_path / "bank.pt", at_cost(0.3), TAU_MAX)
    assert isinstance(loaded.predict, RegionalValue)
    np.testing.assert_array_equal(loaded.predict.half_widths, [0.4, 1.0])
    assert card["training"]["far_field"]["grid"]["shape"] == [7, 7, 8]
    assert main(["bank", *paths, "--far-field-grid", "7,7,2", "--out", str(tmp_path), "--name", "other"]) != 0
    assert "grid shape" in capsys.readouterr().err


SEGMENTS = [[1.0, 1.0], [0.6, 0.15]]


def saved_network(tmp_path):
    """A single-S network of two training segments (the three-segment tradeoff network's kind of card)."""
    path = tmp_path / "network.pt"
    training = {"sampling_boxes": [[0.7, 0.4, 0.4], [0.3, 1.5, 1.5]], "reference_points": SEGMENTS,
                "reference_spread": 0.3}
    card = expected_card(at_cost(0.1), TAU_MAX) | {"value_baseline": "sampling_lower_bound", "steps": 4,
                                                    "converged": True, "wall_time_s": 1.0, "training": training}
    save_checkpoint(path, polynomial_member(2.0), card, overwrite=True)
    return path


def test_a_network_gets_one_grid_per_training_segment_and_decides_on_the_nearest(tmp_path):
    from selftrig_ros.core.artifacts import load_checkpoint
    from selftrig_ros.core.dp.approximators import FarFieldApproximator

    network, card = load_checkpoint(saved_network(tmp_path))
    far_network, far_card = add_far_field(network, card, grid=SMALL_GRID, region_cap=(0.5, 1.6))
    assert isinstance(far_network, FarFieldApproximator)
    assert far_network.settings.near_region == (0.5, 1.5)  # the cap within the widest training box
    assert [entry["reference"] for entry in far_card["training"]["far_field"]["solves"]] == SEGMENTS
    path = tmp_path / "far.pt"
    save_checkpoint(path, far_network, far_card)
    loaded, _ = load_value_network(path, at_cost(0.1), TAU_MAX)
    assert isinstance(loaded.predict, RegionalValue)
    policy = AdpPolicy(problem=at_cost(0.1), tau_max=TAU_MAX, value_fn=loaded.predict)
    assert policy.compiled
    alone = load_value_network(tmp_path / "network.pt", at_cost(0.1), TAU_MAX)[0].predict
    for index, segment in enumerate(SEGMENTS):
        w_hat = np.array(segment) + 0.05  # transmitted near this segment: its grid decides beyond the region
        solution = solve(at_cost(0.1), TAU_MAX, np.array(segment), SMALL_GRID)
        grid_policy = AdpPolicy(problem=at_cost(0.1), tau_max=TAU_MAX, value_fn=lambda f, g=solution.value_fn: g(f))
        near_policy = AdpPolicy(problem=at_cost(0.1), tau_max=TAU_MAX, value_fn=alone)
        for state, expected in ((NEAR[0], near_policy), (FAR[0], grid_policy), (FAR[1], grid_policy)):
            decision = policy.decide(state, w_hat)
            assert decision.tau == pytest.approx(expected.intervals(state[None], w_hat[None])[0][0], rel=1e-9)
            assert decision.info.get("far_field", False) == (expected is grid_policy)
    with pytest.raises(ModelFileError, match="far field already"):
        add_far_field(far_network, far_card, grid=SMALL_GRID, region_cap=(0.5, 1.6))
    with pytest.raises(ModelFileError, match="baseline"):
        add_far_field(network, card | {"value_baseline": "other"}, grid=SMALL_GRID, region_cap=(0.5, 1.6))


def test_selftrig_far_field_writes_the_network_with_its_grids(tmp_path, capsys):
    from selftrig_ros.cli import main

    assert main(["far-field", str(saved_network(tmp_path)), "--far-field-grid", "7,7,8", "--far-field-box", "3",
                 "--far-field-reference", "1,1", "--out", str(tmp_path), "--name", "far"]) == 0
    assert "wrote" in capsys.readouterr().out
    loaded, card = load_value_network(tmp_path / "far.pt", at_cost(0.1), TAU_MAX)
    assert isinstance(loaded.predict, RegionalValue) and card["training"]["far_field"]["references"] == [[1.0, 1.0]]
    assert main(["far-field", str(tmp_path / "far.pt"), "--far-field-grid", "7,7,8", "--out", str(tmp_path),
                 "--name", "again"]) != 0
    assert "far field already" in capsys.readouterr().err


def test_the_controller_policy_knows_the_references_its_value_was_trained_on():
    """The shipped bank is a (1, 1)-segment value, the tradeoff network one of three segments
    +-0.3, the paper network one of the whole reference box: a decision elsewhere says so (the
    trigger controller counts them in /diagnostics)."""
    import json
    from pathlib import Path

    from selftrig_ros.core.models import trained_references
    from selftrig_ros.nodes.trigger_controller import ControllerParams, build_policy

    models = Path(__file__).resolve().parents[1] / "models"
    assert trained_references(json.loads((models / "value_net.json").read_text())) is None
    network = trained_references(json.loads((models / "value_net_tradeoff_far.json").read_text()))
    assert network.half_width == 0.3 and network.covers(np.array([0.8, 0.4])) and not network.covers([1.5, 0.5])
    cfg = ControllerParams(policy="adp", problem="tradeoff", sampling_cost=0.05,
                           model_path=str(models / "value_net_tradeoff_s.pt"))
    policy, reason = build_policy(cfg, cfg.problem_config())
    assert reason is None
    state = np.array([0.1, 0.2, 0.1])
    assert "off_trained_references" not in policy.decide(state, np.array([1.0, 1.0])).info
    assert policy.decide(state, np.array([0.6, 0.15])).info["off_trained_references"] is True
