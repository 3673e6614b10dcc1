"""The compiled decision path against its numpy reference.

core.dp.kernels.interval_outcomes against interval_outcome + the C_x clip of the Bellman
operator; each approximator's ``at_reference`` kernel against its ``predict``; AdpPolicy.decide
on the kernels against AdpPolicy.intervals (numpy) for both shipped models. Agreement is to
rounding (1e-12 relative), decisions are the same intervals.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.dp.approximators import make_approximator
from selftrig_ros.core.dp.bellman import BellmanOperator, RegionalValue
from selftrig_ros.core.dp.quadrature import tensor_expectation_rule
from selftrig_ros.core.dp.value_iteration import LowerBoundedValue, SamplingCostConditionedValue
from selftrig_ros.core.dp import kernels
from selftrig_ros.core.dynamics.model import _time_points, control_law, interval_outcome, wrap_angle
from selftrig_ros.core.models import load_value_network
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem
from selftrig_ros.core.stability.taumax import ConstantTauMax

torch.set_num_threads(1)
MODELS = Path(__file__).resolve().parents[1] / "models"
PROBLEM = ProblemConfig()
RELATIVE = 1e-12


def assert_close(actual, desired):
    """Equal to rounding: within 1e-12 of the largest magnitude (a value near 0 is a difference of large terms)."""
    np.testing.assert_allclose(actual, desired, rtol=0, atol=RELATIVE * np.abs(desired).max())


def test_wrap_angle_kernel_is_the_numpy_wrap_bit_for_bit():
    angles = np.concatenate([np.pi * np.arange(-7, 8), np.nextafter(np.pi * np.arange(-7, 8), np.inf),
                             np.nextafter(np.pi * np.arange(-7, 8), -np.inf),
                             np.random.default_rng(0).uniform(-40, 40, 500)])
    compiled = np.array([kernels.wrap_angle(a) for a in angles])
    np.testing.assert_array_equal(compiled, wrap_angle(angles))
    assert compiled.min() > -np.pi and compiled.max() == np.pi


def _outcome_cases(rng):
    """(x, w_hat, u, taus) of random states plus the edge cases of the formulas."""
    for case in range(120):
        x = rng.uniform([-3, -3, -np.pi], [3, 3, np.pi])
        w_hat = rng.uniform([0.2, -0.2], [2.4, 2.4])
        if case % 4 == 0:
            x[2] = rng.choice([-np.pi, np.pi, np.nextafter(-np.pi, 0.0), np.nextafter(np.pi, 0.0)])
        if case % 5 == 1:
            w_hat[1] = 0.3  # the e_w nodes at +0.3 give a true w_r of 0: sinc at 0 for R2
        u = control_law(x[None], w_hat[None], PROBLEM.gains)[0]
        if case % 6 == 2:
            u[1] = 0.0  # sinc at 0 for R1
        if case % 7 == 3:
            x[:2] = rng.uniform(-60, 60, 2)  # far outside the C_x of the check below
        taus = np.linspace(PROBLEM.tau_min, rng.uniform(0.05, 3.0), 16)
        yield x, w_hat, u, taus


def test_interval_outcomes_equal_interval_outcome_and_the_c_x_clip():
    e_w, _ = tensor_expectation_rule(PROBLEM.noise.e_w_half_width, 3)
    points, unit_weights = _time_points(8)
    cost = PROBLEM.cost
    x_half_width = 5.0
    clipped_total = 0
    for x, w_hat, u, taus in _outcome_cases(np.random.default_rng(1)):
        running, successors, clipped = kernels.interval_outcomes(
            x, u, w_hat, e_w, taus, points, unit_weights, np.asarray(cost.q), np.asarray(cost.r), cost.log_gamma,
            x_half_width)
        w_true = w_hat[None, None, :] - e_w[None, :, :]
        ref_running, ref_end = interval_outcome(x[None, None, :], u[None, None, :], w_true, taus[:, None], cost)
        ref_end = ref_end.reshape(-1, 3)
        outside = int(np.count_nonzero((np.abs(ref_end[:, :2]) > x_half_width).any(axis=1)))
        ref_end[:, :2] = np.clip(ref_end[:, :2], -x_half_width, x_half_width)
        np.testing.assert_allclose(running, ref_running, rtol=RELATIVE, atol=0)
        np.testing.assert_allclose(successors, ref_end, rtol=0, atol=RELATIVE * 10)
        assert clipped == outside
        assert successors[:, 2].min() > -np.pi and successors[:, 2].max() <= np.pi
        clipped_total += clipped
    assert clipped_total > 0  # the clip was exercised


def _randomised(approximator, rng, scale=0.5):
    """Every parameter drawn at random: the kernels must see all of them (zero output weights,
    the quadratic_residual's initial state, would hide the residual)."""
    approximator.load_state_dict({key: torch.from_numpy(scale * rng.standard_normal(tuple(tensor.shape)))
                                  for key, tensor in approximator.state_dict().items()})
    return approximator


def _value_rows(rng, domain, n=400):
    """States (n, 3) over and beyond the box (clipped by predict), near the origin (the residual's window)."""
    near = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi], (n // 2, 3))
    wide = rng.uniform([-2 * domain.x_half_width] * 2 + [-np.pi], [2 * domain.x_half_width] * 2 + [np.pi], (n - n // 2, 3))
    return np.concatenate([near, wide])


SINGLE_S = [
    {"kind": "mlp", "hidden": 12},
    {"kind": "mlp", "hidden": 12, "position_scale": 2.0, "output_offset": 40.0, "output_scale": 30.0},
    {"kind": "quadratic_residual", "hidden": 10},
    {"kind": "quadratic_residual", "hidden": 10, "segments": [[1.0, 1.0], [2.0, 0.2], [0.4, 2.0]],
     "reference_slopes": True, "window_heading": 2.0},
    {"kind": "polynomial", "degree": 4},
    {"kind": "polynomial", "degree": 6, "window_radius": 0.8, "window_heading": 2.0},
]
CONDITIONED = [
    {"kind": "mlp", "hidden": 12, "position_scale": 1.0, "sampling_cost_range": [0.01, 100.0]},
    {"kind": "quadratic_residual", "hidden": 10, "segments": [[1.0, 1.0], [2.0, 0.2]], "reference_slopes": True,
     "sampling_cost_range": [0.01, 100.0], "cost_knots": 5},
]
REFERENCES = np.array([[1.0, 1.0], [2.1, 0.1], [0.5, 2.3], [3.0, -1.0]])  # the last one outside the box


@pytest.mark.parametrize("config", SINGLE_S, ids=lambda c: f"{c['kind']}-{len(c)}")
def test_at_reference_equals_predict(config):
    rng = np.random.default_rng(2)
    approximator = _randomised(make_approximator(config, domain=PROBLEM.domain, rng=rng), rng)
    states = _value_rows(rng, PROBLEM.domain)
    for w_hat in REFERENCES:
        reference = approximator.predict(np.column_stack([states, np.tile(w_hat, (states.shape[0], 1))]))
        assert_close(approximator.at_reference(w_hat)(states), reference)


@pytest.mark.parametrize("config", CONDITIONED, ids=lambda c: c["kind"])
@pytest.mark.parametrize("sampling_cost", [0.01, 0.05, 1.0, 37.0, 100.0])
def test_at_reference_of_a_network_conditioned_on_s_equals_predict(config, sampling_cost):
    rng = np.random.default_rng(3)
    approximator = _randomised(make_approximator(config, domain=PROBLEM.domain, rng=rng), rng)
    states = _value_rows(rng, PROBLEM.domain)
    for w_hat in REFERENCES:
        rows = np.column_stack([states, np.tile(w_hat, (states.shape[0], 1)), np.full(states.shape[0], sampling_cost)])
        assert_close(approximator.at_reference(w_hat, sampling_cost)(states), approximator.predict(rows))


def _bank(rng, members=SINGLE_S):
    knots = [0.01, 0.1, 1.0, 10.0]
    configs = [members[i % len(members)] for i in range(len(knots))]
    bank = make_approximator({"kind": "cost_bank", "knots": knots, "members": configs}, domain=PROBLEM.domain, rng=rng)
    for member in bank.members:
        _randomised(member, rng)
    return bank


@pytest.mark.parametrize("members", [SINGLE_S[:4], SINGLE_S[2:]], ids=["networks", "with-polynomials"])
@pytest.mark.parametrize("sampling_cost", [0.01, 0.1, 0.05, 3.0, 10.0, 50.0])
def test_cost_bank_at_reference_equals_predict_at_and_between_knots(sampling_cost, members):
    rng = np.random.default_rng(4)
    bank = _bank(rng, members)
    states = _value_rows(rng, PROBLEM.domain)
    for w_hat in REFERENCES[:3]:
        rows = np.column_stack([states, np.tile(w_hat, (states.shape[0], 1)), np.full(states.shape[0], sampling_cost)])
        assert_close(bank.at_reference(w_hat, sampling_cost)(states), bank.predict(rows))


def test_cost_bank_has_no_kernel_when_a_member_it_needs_has_none():
    rng = np.random.default_rng(5)
    bank = _bank(rng, members=[{"kind": "mlp", "hidden": 4}, {"kind": "grid", "points_per_axis": [3, 3, 3, 3, 3]}])
    assert bank.at_reference(np.array([1.0, 1.0]), 0.01) is not None  # member 0 alone: an mlp
    assert bank.at_reference(np.array([1.0, 1.0]), 0.05) is None  # blends in the grid member


def _assert_same_decisions(policy: AdpPolicy, problem: ProblemConfig, count: int, seed: int) -> None:
    assert policy.compiled
    rng = np.random.default_rng(seed)
    domain = problem.domain
    x = rng.uniform([-1.5, -1.5, -np.pi], [1.5, 1.5, np.pi], (count, 3))
    x[::10, :2] *= 40.0  # some far outside, clipped successors
    w_hat = rng.uniform([domain.v_r_range[0], domain.w_r_range[0]], [domain.v_r_range[1], domain.w_r_range[1]],
                        (count, 2))
    tau, q, bound = policy.intervals(x, w_hat)
    for i in range(count):
        decision = policy.decide(x[i], w_hat[i])
        assert decision.tau == pytest.approx(tau[i], rel=RELATIVE, abs=0)
        assert decision.expected_cost == pytest.approx(q[i], rel=RELATIVE, abs=0)
        assert decision.tau_max == bound[i]


def test_compiled_decisions_equal_numpy_for_the_paper_network():
    tau_max = build_tau_max(PROBLEM)
    value, _ = load_value_network(MODELS / "value_net.pt", PROBLEM, tau_max)
    assert isinstance(value, LowerBoundedValue) and value.inner.kind == "mlp"
    _assert_same_decisions(AdpPolicy(problem=PROBLEM, tau_max=tau_max, value_fn=value.predict), PROBLEM, 300, 6)


def test_compiled_decisions_equal_numpy_for_the_sampling_cost_bank_between_knots():
    problem = load_problem("tradeoff", ["cost.sampling_cost=0.05"])
    tau_max = build_tau_max(problem)
    value, _ = load_value_network(MODELS / "value_net_tradeoff_s.pt", problem, tau_max)
    assert isinstance(value, SamplingCostConditionedValue) and value.inner.kind == "cost_bank"
    # The shipped bank has a grid far field: the states below fall on both sides of its near region.
    assert isinstance(value.predict, RegionalValue)
    _assert_same_decisions(AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict), problem, 300, 7)


def test_compiled_decisions_equal_numpy_for_the_tradeoff_network_with_its_far_field():
    problem = load_problem("tradeoff")
    tau_max = build_tau_max(problem)
    value, _ = load_value_network(MODELS / "value_net_tradeoff_far.pt", problem, tau_max)
    assert isinstance(value, LowerBoundedValue) and value.inner.kind == "far_field"
    # One grid per segment: the states below fall on both sides of the near region, at references
    # spread over the domain (each nearest to one of the three segments).
    assert isinstance(value.predict, RegionalValue)
    _assert_same_decisions(AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict), problem, 300, 11)


def test_compiled_decisions_equal_numpy_without_a_known_floor_and_follow_training():
    rng = np.random.default_rng(8)
    tau_max = ConstantTauMax(problem=PROBLEM, value=0.6)
    network = _randomised(make_approximator({"kind": "mlp", "hidden": 16, "output_offset": 700.0},
                                            domain=PROBLEM.domain, rng=rng), rng)
    # A bare predict (max(V, V_lb) per row) and a FlooredValue of another provider object (the same).
    other_provider = LowerBoundedValue(network, problem=PROBLEM, tau_max=ConstantTauMax(problem=PROBLEM, value=0.6))
    for value_fn in (network.predict, other_provider.predict):
        assert not BellmanOperator(problem=PROBLEM, tau_max=tau_max).knows_floor_of(value_fn)
        _assert_same_decisions(AdpPolicy(problem=PROBLEM, tau_max=tau_max, value_fn=value_fn), PROBLEM, 40, 9)
    policy = AdpPolicy(problem=PROBLEM, tau_max=tau_max, value_fn=network.predict)
    before = policy.decide(np.array([0.5, -0.3, 0.2]), np.array([1.0, 1.0])).expected_cost
    rows = np.column_stack([_value_rows(rng, PROBLEM.domain, 64), np.ones((64, 2))])
    network.fit_step(rows, np.full(64, 1500.0))  # the parameters change in place
    after = policy.decide(np.array([0.5, -0.3, 0.2]), np.array([1.0, 1.0])).expected_cost
    assert after != before
    _assert_same_decisions(policy, PROBLEM, 40, 10)


def test_an_arbitrary_value_function_keeps_the_numpy_path():
    def bowl(features):
        return 300.0 + (features[:, :3] ** 2).sum(axis=1)

    tau_max = ConstantTauMax(problem=PROBLEM, value=0.6)
    policy = AdpPolicy(problem=PROBLEM, tau_max=tau_max, value_fn=bowl)
    assert not policy.compiled
    grid = make_approximator({"kind": "grid", "points_per_axis": [3, 3, 3, 3, 3]}, domain=PROBLEM.domain,
                             rng=np.random.default_rng(0))
    assert not AdpPolicy(problem=PROBLEM, tau_max=tau_max, value_fn=grid.predict).compiled
    decision = policy.decide(np.array([0.5, -0.3, 0.2]), np.array([1.0, 1.0]))
    tau, q, _ = policy.intervals(np.array([[0.5, -0.3, 0.2]]), np.array([[1.0, 1.0]]))
    assert (decision.tau, decision.expected_cost) == (tau[0], q[0])


def test_per_transmission_discounting_is_compiled_too():
    problem = dataclasses.replace(PROBLEM, cost=dataclasses.replace(PROBLEM.cost, discounting="per_transmission"))
    rng = np.random.default_rng(11)
    tau_max = ConstantTauMax(problem=problem, value=0.6)
    network = _randomised(make_approximator({"kind": "quadratic_residual", "hidden": 8}, domain=problem.domain,
                                            rng=rng), rng)
    value = LowerBoundedValue(network, problem=problem, tau_max=tau_max)
    _assert_same_decisions(AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict), problem, 40, 12)
