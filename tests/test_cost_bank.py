"""The cost bank: networks trained at one sampling cost each, one artifact for the range of S.

Checked against the members themselves: at a knot the bank's value is that member's value
exactly, between two knots the excess is the log-S blend of the two, and the assembled file loads
like any conditioned network (core.models.load_value_network), refusing members that do not
belong together."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from selftrig_ros.core.dp.approximators import CostBankApproximator, make_approximator
from selftrig_ros.core.artifacts import save_checkpoint
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.models import assemble_cost_bank, load_value_network
from selftrig_ros.core.stability.taumax import ConstantTauMax
from selftrig_ros.core.dp.value_iteration import SamplingCostConditionedValue, expected_card, with_baseline
from selftrig_ros.core.dp.bellman import BellmanOperator

torch.set_num_threads(1)
PROBLEM = ProblemConfig()
TAU_MAX = ConstantTauMax(problem=PROBLEM, value=0.4)
FEATURES = np.array([[0.2, -0.1, 0.05, 1.0, 1.0], [-1.5, 0.7, 2.0, 0.6, 0.15], [30.0, -20.0, -1.0, 2.0, 2.0]])


def at_cost(problem: ProblemConfig, sampling_cost: float) -> ProblemConfig:
    return dataclasses.replace(problem, cost=dataclasses.replace(problem.cost, sampling_cost=sampling_cost))


def member(seed: int):
    """A small trained-looking single-S network (random weights, fitted once to a bowl)."""
    approximator = make_approximator({"kind": "mlp", "hidden": 8, "output_scale": 5.0}, domain=PROBLEM.domain,
                                     rng=np.random.default_rng(seed))
    rows = np.random.default_rng(seed + 10).uniform([-5, -5, -np.pi, 0.2, -0.2], [5, 5, np.pi, 2.4, 2.4], (64, 5))
    approximator.fit_step(rows, (seed + 1) * (rows[:, 0] ** 2 + rows[:, 1] ** 2))
    return approximator


def saved_member(tmp_path, sampling_cost: float, seed: int, problem: ProblemConfig = PROBLEM,
                 baseline: str = "sampling_lower_bound"):
    path = tmp_path / f"member_{sampling_cost:g}.pt"
    card = expected_card(at_cost(problem, sampling_cost), TAU_MAX) | {"value_baseline": baseline, "steps": 10,
                                                                      "converged": True, "wall_time_s": 1.0}
    save_checkpoint(path, member(seed), card, overwrite=True)
    return path


def test_the_bank_is_each_member_at_its_knot_and_the_log_s_blend_between():
    members = [member(0), member(1), member(2)]
    bank = make_approximator({"kind": "cost_bank", "knots": [0.01, 1.0, 100.0],
                              "members": [m.config() for m in members]}, domain=PROBLEM.domain,
                             rng=np.random.default_rng(0))
    assert isinstance(bank, CostBankApproximator) and bank.settings.sampling_cost_range == (0.01, 100.0)
    bank.load_state_dict({f"member{i}.{k}": v for i, m in enumerate(members) for k, v in m.state_dict().items()})
    for cost, index in ((0.01, 0), (1.0, 1), (100.0, 2)):
        rows = np.c_[FEATURES, np.full(len(FEATURES), cost)]
        np.testing.assert_allclose(bank.predict(rows), members[index].predict(FEATURES), rtol=1e-12)
    # S = 10: log 10 lies halfway between log 1 and log 100.
    halfway = 0.5 * (members[1].predict(FEATURES) + members[2].predict(FEATURES))
    np.testing.assert_allclose(bank.predict(np.c_[FEATURES, np.full(3, 10.0)]), halfway, rtol=1e-12)
    # A quarter of the way in log S from 0.01 to 1 (S = 10^-1.5).
    quarter = 0.25 * members[1].predict(FEATURES) + 0.75 * members[0].predict(FEATURES)
    np.testing.assert_allclose(bank.predict(np.c_[FEATURES, np.full(3, 10 ** -1.5)]), quarter, rtol=1e-12)
    with pytest.raises(ConfigError, match="not trained itself"):
        bank.fit_step(np.c_[FEATURES, np.ones(3)], np.ones(3))
    with pytest.raises(ModelFileError, match="names no member"):
        bank.load_state_dict({"member7.x": torch.zeros(1)})


@pytest.mark.parametrize("config, needle", [
    ({"knots": [1.0], "members": [{"kind": "mlp"}]}, "at least two"),
    ({"knots": [1.0, 1.0], "members": [{"kind": "mlp"}] * 2}, "increase"),
    ({"knots": [0.0, 1.0], "members": [{"kind": "mlp"}] * 2}, "> 0"),
    ({"knots": [1.0, 2.0], "members": [{"kind": "mlp"}]}, "one approximator configuration per knot"),
    ({"knots": [1.0, 2.0], "members": [{"kind": "mlp"}, {"kind": "cost_bank"}]}, "another kind"),
])
def test_bad_bank_configurations_are_refused_by_name(config, needle):
    with pytest.raises(ConfigError, match=needle):
        make_approximator({"kind": "cost_bank", **config}, domain=PROBLEM.domain, rng=np.random.default_rng(0))


def test_an_assembled_bank_loads_as_a_conditioned_network_equal_to_its_members(tmp_path):
    paths = [saved_member(tmp_path, 10.0, 1), saved_member(tmp_path, 0.1, 0)]  # out of order on purpose
    bank, card = assemble_cost_bank(paths)
    assert bank.settings.knots == (0.1, 10.0) and card["training"]["sampling_cost_range"] == [0.1, 10.0]
    assert [m["network"] for m in card["training"]["bank"]] == ["member_0.1.pt", "member_10.pt"]
    target = tmp_path / "bank.pt"
    save_checkpoint(target, bank, card)
    for cost, path in ((0.1, paths[1]), (10.0, paths[0])):
        loaded, _ = load_value_network(target, at_cost(PROBLEM, cost), TAU_MAX)
        alone, _ = load_value_network(path, at_cost(PROBLEM, cost), TAU_MAX)
        assert isinstance(loaded, SamplingCostConditionedValue)
        np.testing.assert_allclose(loaded.predict(FEATURES), alone.predict(FEATURES), rtol=1e-12)
    # In between, V = S V_lb1 + the blend of the members' excesses.
    between, _ = load_value_network(target, at_cost(PROBLEM, 1.0), TAU_MAX)
    operator = BellmanOperator(problem=at_cost(PROBLEM, 1.0), tau_max=TAU_MAX)
    members = [with_baseline(member(seed), "none", operator) for seed in (0, 1)]
    floor = 1.0 / (1.0 - PROBLEM.cost.gamma ** 0.4)
    expected = floor + 0.5 * (members[0].predict(FEATURES) + members[1].predict(FEATURES))
    np.testing.assert_allclose(between.predict(FEATURES), expected, rtol=1e-9)
    with pytest.raises(ModelFileError, match="outside the range"):
        load_value_network(target, at_cost(PROBLEM, 20.0), TAU_MAX)
    assert math.isclose(card["wall_time_s"], 2.0) and card["converged"] is True


def test_members_that_do_not_belong_together_are_refused(tmp_path):
    first = saved_member(tmp_path, 0.1, 0)
    with pytest.raises(ModelFileError, match="at least two"):
        assemble_cost_bank([first])
    with pytest.raises(ModelFileError, match="both trained for sampling_cost 0.1"):
        assemble_cost_bank([first, first])
    other = dataclasses.replace(PROBLEM, cost=dataclasses.replace(PROBLEM.cost, q=(1.0, 1.0, 1.0)))
    (tmp_path / "other").mkdir()
    with pytest.raises(ModelFileError, match="problem.cost"):
        assemble_cost_bank([first, saved_member(tmp_path / "other", 1.0, 1, problem=other)])
    (tmp_path / "none").mkdir()
    with pytest.raises(ModelFileError, match="'sampling_lower_bound'"):
        assemble_cost_bank([first, saved_member(tmp_path / "none", 1.0, 1, baseline="none")])


def test_a_bank_extended_by_a_member_keeps_its_members_and_widens_its_range(tmp_path):
    bank_path = tmp_path / "bank.pt"
    bank, card = assemble_cost_bank([saved_member(tmp_path, 0.1, 0), saved_member(tmp_path, 10.0, 1)])
    save_checkpoint(bank_path, bank, card, overwrite=True)
    (tmp_path / "new").mkdir()
    extended, extended_card = assemble_cost_bank([bank_path, saved_member(tmp_path / "new", 0.01, 2)])
    assert extended.settings.knots == (0.01, 0.1, 10.0)
    assert extended_card["training"]["sampling_cost_range"] == [0.01, 10.0]
    assert [record["network"] for record in extended_card["training"]["bank"]] == ["member_0.01.pt", "member_0.1.pt",
                                                                                     "member_10.pt"]
    target = tmp_path / "extended.pt"
    save_checkpoint(target, extended, extended_card, overwrite=True)
    for cost in (0.1, 1.0, 10.0):  # at and between the old knots: the old bank exactly
        grown, _ = load_value_network(target, at_cost(PROBLEM, cost), TAU_MAX)
        before, _ = load_value_network(bank_path, at_cost(PROBLEM, cost), TAU_MAX)
        np.testing.assert_allclose(grown.predict(FEATURES), before.predict(FEATURES), rtol=1e-12)
    newest, _ = load_value_network(target, at_cost(PROBLEM, 0.01), TAU_MAX)
    alone, _ = load_value_network(tmp_path / "new" / "member_0.01.pt", at_cost(PROBLEM, 0.01), TAU_MAX)
    np.testing.assert_allclose(newest.predict(FEATURES), alone.predict(FEATURES), rtol=1e-12)
    (tmp_path / "again").mkdir()
    with pytest.raises(ModelFileError, match="both trained for sampling_cost 10"):
        assemble_cost_bank([bank_path, saved_member(tmp_path / "again", 10.0, 3)])
