"""Grid reference optimum: interpolation, value/policy iteration, policy evaluation, comparisons."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selftrig_ros.core.dp import reference_optimum as ro
from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import InvalidInputError
from selftrig_ros.core.stability.taumax import make_tau_max

SEGMENT = np.array([1.0, 1.0])
COARSE = ro.GridSpec(shape=(7, 7, 6), half_width=3.0)
FAST = BellmanSettings(tau_grid=8, refine_starts=1, golden_iterations=6)


@pytest.fixture(scope="module")
def problem():
    return ProblemConfig()


@pytest.fixture(scope="module")
def tau_max(problem):
    return make_tau_max({"name": "constant", "value": 0.6}, problem)


@pytest.fixture(scope="module")
def operator(problem, tau_max):
    return BellmanOperator(problem=problem, tau_max=tau_max, settings=FAST)


@pytest.fixture(scope="module")
def solution(problem, tau_max):
    return ro.solve(problem, tau_max, SEGMENT, COARSE, 1e-3, settings=FAST)


def test_interpolation_reproduces_multilinear_functions_and_is_periodic():
    spec = ro.GridSpec(shape=(5, 6, 8), half_width=2.0)
    nodes = spec.nodes()
    h3 = spec.spacing[2]
    # A function multilinear in (x1, x2) and in the periodic x3 coordinate measured from the
    # node at -pi + h3: it is exactly piecewise multilinear on the grid except across the seam.
    def exact(points):
        return 1.0 + 2.0 * points[:, 0] - 0.5 * points[:, 1] + 0.25 * points[:, 0] * points[:, 1] * (1 + points[:, 2])

    values = ro.GridValueFunction(spec, exact(nodes))
    rng = np.random.default_rng(1)
    # x3 inside one interior cell range, away from the periodic seam (pi, -pi + h3).
    points = np.column_stack([rng.uniform(-2, 2, (200, 2)), rng.uniform(-math.pi + h3, math.pi, 200)])
    np.testing.assert_allclose(values(points), exact(points), rtol=0, atol=1e-12)
    features = np.column_stack([points, np.full((200, 2), 7.0)])  # reference columns are ignored
    np.testing.assert_allclose(values(features), exact(points), rtol=0, atol=1e-12)
    # Nodes are reproduced; x3 and x3 + 2 pi k give the same value (periodic).
    np.testing.assert_allclose(values(nodes), exact(nodes), atol=1e-12)
    shifted = points + np.array([0.0, 0.0, 2 * math.pi])
    np.testing.assert_allclose(values(shifted), values(points), atol=1e-12)
    # Across the seam the periodic neighbour is used: halfway between the node at pi and the
    # first node (-pi + h3), the value is the mean of the two node values.
    seam = np.array([[0.5, -1.0, -math.pi + 0.5 * h3]])
    at_pi = np.array([[0.5, -1.0, math.pi]])
    first = np.array([[0.5, -1.0, -math.pi + h3]])
    np.testing.assert_allclose(values(seam), 0.5 * (exact(at_pi) + exact(first)), atol=1e-12)
    # Outside the box x1, x2 are clipped and counted.
    before = values.clipped
    np.testing.assert_allclose(values(np.array([[5.0, 0.0, 0.0]])), values(np.array([[2.0, 0.0, 0.0]])))
    assert values.clipped == before + 1


def test_grid_rejects_bad_inputs():
    with pytest.raises(ValueError, match="grid shape"):
        ro.GridSpec(shape=(1, 5, 5))
    with pytest.raises(ValueError, match="half_width"):
        ro.GridSpec(half_width=-1.0)
    with pytest.raises(InvalidInputError, match="node values"):
        ro.GridValueFunction(COARSE, np.zeros(3))


def test_policy_model_matches_the_operator(operator):
    """c + P V equals the operator's Q at fixed taus for any node values above V_lb."""
    rng = np.random.default_rng(2)
    tau = rng.uniform(0.01, 0.6, COARSE.size)
    cost, matrix, _ = ro.policy_model(operator, COARSE, SEGMENT, tau)
    lower_bound = float(operator.value_lower_bound(SEGMENT[None, :])[0])
    values = rng.uniform(lower_bound, lower_bound + 150.0, COARSE.size)
    q = operator.q_values(COARSE.nodes(), np.tile(SEGMENT, (COARSE.size, 1)), tau[:, None],
                          ro.GridValueFunction(COARSE, values))[0][:, 0]
    np.testing.assert_allclose(cost + matrix @ values, q, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(matrix.sum(axis=1)).ravel(), operator.discount(tau), rtol=1e-12)


def test_value_iteration_contracts_as_theory_says(problem, tau_max):
    """Pure synchronous VI (exact min over a fixed tau grid): sup-norm residuals shrink by at
    most gamma^tau_min per backup, and V-iteration from the tau_max value decreases monotonically."""
    exact_min = BellmanSettings(tau_grid=8, refine_starts=1, golden_iterations=0)
    solution = ro.solve(problem, tau_max, SEGMENT, COARSE, 1e-2, settings=exact_min,
                        method="value_iteration", max_iterations=400)
    history = np.asarray(solution.residual_history)
    assert solution.converged and solution.residual < 1e-2
    bound = math.exp(problem.cost.log_gamma * problem.tau_min)
    ratios = history[3:] / history[2:-1]
    assert np.all(ratios <= bound * (1 + 1e-9)), ratios.max()
    assert np.all(np.diff(history[3:]) < 0)
    # Same fixed point as policy iteration (within the two stopping errors / (1 - beta)).
    reference = ro.solve(problem, tau_max, SEGMENT, COARSE, 1e-6, settings=exact_min)
    beta = math.exp(problem.cost.log_gamma * 0.6)
    gap = np.max(np.abs(solution.value_fn.values - reference.value_fn.values))
    assert gap <= (1e-2 + 1e-6) / (1 - beta)


def test_policy_evaluation_of_the_optimal_policy_is_the_optimal_value(operator, solution):
    evaluation = ro.evaluate_policy(operator, COARSE, SEGMENT, solution.tau_star, tol=1e-6)
    assert evaluation.error_bound < 1e-6
    np.testing.assert_allclose(evaluation.values, solution.value_fn.values, rtol=0, atol=1e-3)


def test_optimum_beats_tau_max_and_a_deliberately_bad_policy(problem, operator, solution):
    tau_star_everywhere = ro.evaluate_policy(operator, COARSE, SEGMENT, np.full(COARSE.size, 0.6), tol=1e-4)
    assert np.all(solution.value_fn.values <= tau_star_everywhere.values + 1e-3)
    bad = ro.evaluate_policy(operator, COARSE, SEGMENT, np.full(COARSE.size, problem.tau_min), tol=1e-2)
    assert np.all(bad.values > solution.value_fn.values + 100.0)
    assert solution.converged and solution.residual < 1e-3
    assert 0.0 <= solution.clipped_fraction < 1.0


def test_compare_reports_excess_costs(problem, tau_max, solution):
    states = np.array([[0.0, 0.5, 0.0], [0.5, -0.5, 0.3]])
    # A stand-in "network": the grid value plus a bump that pulls tau* away from the optimum.
    def shifted(features):
        return solution.value_fn(features) + 50.0 * np.exp(-np.sum(features[:, :2] ** 2, axis=1))

    report = ro.compare_to_reference(problem, tau_max, shifted, solution, states)
    assert set(report["policies"]) == {"tau_max", "grid", "adp"}
    for name, entry in report["policies"].items():
        assert entry["relative_excess"]["min"] >= -1e-5, name  # nothing beats the optimum
    assert report["policies"]["grid"]["relative_excess"]["max"] < 1e-4
    assert report["value_gap"]["max"] > 0.0
    without = ro.compare_to_reference(problem, tau_max, None, solution, states)
    assert "adp" not in without["policies"] and without["value_gap"] is None


def test_grid_policy_refuses_another_segment(problem, tau_max, solution):
    policy = ro.GridPolicy(problem=problem, tau_max=tau_max, solution=solution)
    decision = policy.decide(np.array([0.0, 0.5, 0.0]), SEGMENT)
    assert problem.tau_min <= decision.tau <= 0.6
    with pytest.raises(InvalidInputError, match="belongs to"):
        policy.decide(np.array([0.0, 0.5, 0.0]), np.array([2.0, 2.0]))


def test_batched_adp_intervals_equal_single_decisions(problem, tau_max, solution):
    policy = ro.GridPolicy(problem=problem, tau_max=tau_max, solution=solution)
    states = np.array([[0.0, 0.5, 0.0], [2.5, -2.5, 3.0], [-1.0, 2.0, -2.0]])
    tau, q, _ = policy.intervals(states, np.tile(SEGMENT, (3, 1)))
    for row, state in enumerate(states):
        decision = policy.decide(state, SEGMENT)
        assert decision.tau == tau[row] and decision.expected_cost == q[row]


def test_decision_margins_on_a_cheap_transmission_problem():
    """Where transmitting is cheap, the margin against "transmit again at once" is ~S.

    Q(x, tau) -> S + V(x) as tau -> tau_min, so Q(tau_min) - V(x) = S up to terms of order tau_min
    (running cost and the drift of V over tau_min); between nodes min Q lies below the
    interpolated V by the reported off-node residual. The rise of Q away from tau* grows with
    the distance.
    """
    from selftrig_ros.core.config import CostParams

    cheap = ProblemConfig(cost=CostParams(q=(1.0, 1.0, 1.0), r=(0.01, 0.01), sampling_cost=0.01, gamma=0.96))
    bound = make_tau_max({"name": "constant", "value": 0.8}, cheap)
    spec = ro.GridSpec(shape=(11, 11, 10), half_width=3.0, position_scale=0.3, heading_scale=2.0)
    cheap_solution = ro.solve(cheap, bound, SEGMENT, spec, 1e-3, settings=FAST)
    margins = ro.decision_margins(cheap, bound, cheap_solution, episodes=4, horizon=10.0, burn_in=2, points=41)
    assert margins["states"] > 20
    assert margins["off_node_residual"]["p10"] >= -1e-9
    assert 0.5 * 0.01 < margins["tau_min_over_value"]["p10"] <= margins["tau_min_over_value"]["p90"] < 2.0 * 0.01
    rises = [margins["rise"][offset]["p50"] for offset in (0.05, 0.1, 0.2)]
    assert 0.0 <= rises[0] <= rises[1] <= rises[2]
    assert 0.0 < margins["tau_star_over_tau_max"]["p50"] <= 1.0
    with pytest.raises(Exception, match="burn_in"):
        ro.decision_margins(cheap, bound, cheap_solution, episodes=2, horizon=1.0, burn_in=100)


def test_closed_loop_comparison_starts_every_policy_from_the_given_error(problem, tau_max, solution):
    periodic = {"periodic_0.3": ro.constant_intervals(0.3)}
    far = (2.0, -1.0, 1.5)
    report = ro.closed_loop_comparison(problem, tau_max, solution, periodic, episodes=4, horizon=5.0,
                                       initial_error=far)
    alone = ro.segment_closed_loop(problem, tau_max, SEGMENT, periodic["periodic_0.3"], initial_error=far,
                                   episodes=4, horizon=5.0)
    assert report["initial_error"] == list(far)
    assert report["policies"]["periodic_0.3"]["cost_mean"] == pytest.approx(float(np.mean(alone.cost)), rel=1e-12)
    default = ro.closed_loop_comparison(problem, tau_max, solution, periodic, episodes=4, horizon=5.0)
    assert default["initial_error"] == [0.0, 0.5, 0.0]
    assert default["policies"]["periodic_0.3"]["cost_mean"] < report["policies"]["periodic_0.3"]["cost_mean"]
