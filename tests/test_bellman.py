"""Bellman operator: quadrature and minimisation oracles, discounting forms, batching, bad input."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings, FlooredValue
from selftrig_ros.core.config import CostParams, ProblemConfig
from selftrig_ros.core.errors import ConfigError, InvalidInputError, ShapeError
from selftrig_ros.core.dp.quadrature import golden_section_minimize, simpson_rule, tensor_expectation_rule


def constant_tau_max(value):
    return lambda w_hat: np.full(np.asarray(w_hat).shape[0], value)


def quadratic_value(features):
    """A value-function-like bowl: grows with the tracking error, depends on the reference."""
    x = features[:, :3]
    return 60.0 + 2.0 * (x[:, 0] ** 2 + x[:, 1] ** 2) + 10.0 * x[:, 2] ** 2 + 5.0 * features[:, 3]


def random_states(rng, n, spread=3.0):
    x = np.column_stack([rng.uniform(-spread, spread, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    w_hat = np.column_stack([rng.uniform(0.2, 2.4, n), rng.uniform(-0.2, 2.4, n)])
    return x, w_hat


def test_simpson_is_exact_for_cubics_and_converges_to_gauss_legendre():
    nodes, weights = tensor_expectation_rule((0.3, 0.3), 3)
    cubic = lambda e: 1 + e[:, 0] ** 3 - 2 * e[:, 0] * e[:, 1] ** 2 + e[:, 1] ** 2
    assert weights @ cubic(nodes) == pytest.approx(1 + 0.3**2 / 3, rel=1e-14)
    smooth = lambda e: np.exp(2.0 * e[:, 0]) * np.cos(3.0 * e[:, 1])
    gl_nodes, gl_weights = np.polynomial.legendre.leggauss(30)
    grid = np.stack(np.meshgrid(gl_nodes * 0.3, gl_nodes * 0.3, indexing="ij"), -1).reshape(-1, 2)
    reference = smooth(grid) @ np.outer(gl_weights, gl_weights).ravel() / 4.0
    errors = [abs(w @ smooth(n) - reference) for n, w in (tensor_expectation_rule((0.3, 0.3), p) for p in (3, 5, 9, 17))]
    assert errors[0] < 1e-2
    assert all(later < earlier / 10 for earlier, later in zip(errors, errors[1:]))
    assert errors[-1] < 1e-5


def test_simpson_rejects_even_point_counts():
    with pytest.raises(ConfigError, match="4"):
        simpson_rule(4)


def test_batched_golden_section_matches_scipy_bounded_minimiser():
    rng = np.random.default_rng(0)
    centres = rng.uniform(0.1, 0.9, 50)
    curvature = rng.uniform(0.5, 5.0, 50)
    objective = lambda t: curvature * (t - centres) ** 2 + 0.1 * np.sin(3 * t)
    tau, value = golden_section_minimize(objective, np.zeros(50), np.ones(50), iterations=40)
    for i in range(50):
        ref = minimize_scalar(lambda t: curvature[i] * (t - centres[i]) ** 2 + 0.1 * np.sin(3 * t),
                              bounds=(0, 1), method="bounded", options={"xatol": 1e-10})
        assert tau[i] == pytest.approx(ref.x, abs=1e-6)
        assert value[i] <= ref.fun + 1e-8


def test_operator_minimum_matches_scipy_on_the_true_q_curve():
    rng = np.random.default_rng(1)
    problem = ProblemConfig()
    operator = BellmanOperator(problem=problem, tau_max=constant_tau_max(1.2))
    x, w_hat = random_states(rng, 12)
    result = operator(x, w_hat, quadratic_value)
    for i in range(12):
        q = lambda t: operator.q_values(x[i:i + 1], w_hat[i:i + 1], np.array([[t]]), quadratic_value)[0][0, 0]
        # scipy from the same grid bracket (Q may be multimodal across the whole interval).
        grid = np.linspace(problem.tau_min, 1.2, 200)
        best = grid[np.argmin([q(t) for t in grid])]
        ref = minimize_scalar(q, bounds=(max(problem.tau_min, best - 0.01), min(1.2, best + 0.01)),
                              method="bounded", options={"xatol": 1e-9})
        assert result.value[i] <= min(ref.fun, q(best)) + 1e-6 * abs(ref.fun)
        assert problem.tau_min <= result.tau_star[i] <= result.tau_max[i] == 1.2


def test_q_grid_diagnostics_are_consistent_with_the_value():
    rng = np.random.default_rng(2)
    operator = BellmanOperator(problem=ProblemConfig(), tau_max=constant_tau_max(0.9))
    x, w_hat = random_states(rng, 30)
    result = operator(x, w_hat, quadratic_value)
    assert result.q_grid.shape == result.tau_grid.shape == (30, operator.settings.tau_grid)
    assert np.all(result.value <= result.q_grid.min(axis=1) + 1e-12)


def test_per_transmission_sampling_cost_shifts_value_by_a_constant_and_not_tau():
    """Literal eq. (9): M_S(V + S/(1-g)) = M_0(V) + S/(1-g), so S cannot change tau*."""
    rng = np.random.default_rng(3)
    x, w_hat = random_states(rng, 40)
    literal = ProblemConfig(cost=CostParams(discounting="per_transmission", sampling_cost=15.0))
    free = ProblemConfig(cost=CostParams(discounting="per_transmission", sampling_cost=0.0))
    shift = 15.0 / (1.0 - literal.cost.gamma)
    with_s = BellmanOperator(problem=literal, tau_max=constant_tau_max(1.0))(x, w_hat, lambda f: quadratic_value(f) + shift)
    without = BellmanOperator(problem=free, tau_max=constant_tau_max(1.0))(x, w_hat, quadratic_value)
    np.testing.assert_allclose(with_s.value, without.value + shift, rtol=1e-12)
    np.testing.assert_allclose(with_s.tau_star, without.tau_star, rtol=1e-9)


def test_per_transmission_form_postpones_cost_for_free_so_tau_collapses_to_tau_min():
    """Why SMDP is the default (docs/design.md 1.1): with per-transmission discounting, sampling more
    often discounts the future faster per second: the always-tau_min policy improves on itself."""
    rng = np.random.default_rng(4)
    x, w_hat = random_states(rng, 200, spread=1.0)
    problem = ProblemConfig(cost=CostParams(discounting="per_transmission"))
    operator = BellmanOperator(problem=problem, tau_max=constant_tau_max(1.0))
    # Value of sampling every tau_min near steady state: sum_i g^i (tau_min x'Qx + S).
    scale = 1.0 / (1.0 - problem.cost.gamma)
    always_tau_min = lambda f: scale * (15.0 + problem.tau_min * 0.1 * (f[:, :3] ** 2).sum(axis=1))
    result = operator(x, w_hat, always_tau_min)
    assert np.mean(result.tau_star <= problem.tau_min + 1e-3) > 0.9
    smdp = BellmanOperator(problem=ProblemConfig(), tau_max=constant_tau_max(1.0))(x, w_hat, quadratic_value)
    assert np.median(smdp.tau_star) > 0.1


def test_sampling_cost_lengthens_intervals_under_smdp_discounting():
    rng = np.random.default_rng(5)
    x, w_hat = random_states(rng, 100, spread=1.0)
    taus = []
    for s in (1.0, 15.0, 60.0):
        problem = ProblemConfig(cost=CostParams(sampling_cost=s))
        # S reaches tau* through V, which carries the future sampling costs (here: every 0.5 s).
        future_sampling = s / (1.0 - problem.cost.gamma ** 0.5)
        value = lambda f: quadratic_value(f) + future_sampling
        taus.append(BellmanOperator(problem=problem, tau_max=constant_tau_max(1.5))(x, w_hat, value).tau_star.mean())
    assert taus[0] < taus[1] < taus[2]


@pytest.mark.slow
def test_one_call_handles_100k_states():
    rng = np.random.default_rng(6)
    x, w_hat = random_states(rng, 100_000, spread=100.0)
    settings = BellmanSettings(tau_grid=3, refine_starts=1, golden_iterations=1, time_order=2)
    result = BellmanOperator(problem=ProblemConfig(), tau_max=constant_tau_max(0.8), settings=settings)(x, w_hat, quadratic_value)
    assert result.value.shape == (100_000,) and np.isfinite(result.value).all()
    assert result.clipped_successors > 0  # states near the edge of C_x leave it


def test_states_outside_the_domain_are_clipped_and_counted():
    operator = BellmanOperator(problem=ProblemConfig(), tau_max=constant_tau_max(0.5))
    result = operator(np.array([[150.0, 0.0, 0.0], [0.0, -101.0, 7.0], [1.0, 1.0, 0.1]]), np.ones((3, 2)), quadratic_value)
    assert result.clipped_states == 2


@pytest.mark.parametrize("x, w_hat, error", [
    (np.array([[np.nan, 0.0, 0.0]]), np.ones((1, 2)), InvalidInputError),
    (np.array([[0.0, np.inf, 0.0]]), np.ones((1, 2)), InvalidInputError),
    (np.zeros((2, 4)), np.ones((2, 2)), ShapeError),
    (np.zeros((2, 3)), np.ones((3, 2)), ConfigError),
])
def test_bad_states_are_rejected_with_the_value_named(x, w_hat, error):
    operator = BellmanOperator(problem=ProblemConfig(), tau_max=constant_tau_max(0.5))
    with pytest.raises(error):
        operator(x, w_hat, quadratic_value)


@pytest.mark.parametrize("field, value", [("tau_grid", 2), ("refine_starts", 0), ("simpson_points", 2), ("golden_iterations", -1)])
def test_bad_settings_are_rejected(field, value):
    with pytest.raises(ConfigError):
        dataclasses.replace(BellmanSettings(), **{field: value})


def test_value_lower_bound_is_a_subsolution_so_projecting_onto_it_keeps_the_fixed_point():
    """M(V_lb) >= V_lb: by monotonicity V* = lim M^k V_lb >= V_lb, so clipping below is safe."""
    rng = np.random.default_rng(7)
    x, w_hat = random_states(rng, 300, spread=20.0)
    operator = BellmanOperator(problem=ProblemConfig(), tau_max=lambda w: 0.3 + 0.2 * np.abs(w[:, 1]))
    lower = operator.value_lower_bound(w_hat)
    result = operator(x, w_hat, lambda f: np.zeros(f.shape[0]))
    assert np.all(result.value >= lower)
    np.testing.assert_allclose(lower, 15.0 / (1.0 - 0.96 ** (0.3 + 0.2 * np.abs(w_hat[:, 1]))))


def test_floored_value_shortcut_equals_the_general_projection():
    """An operator that knows V_lb of the successors evaluates only the excess; same numbers."""
    rng = np.random.default_rng(11)
    x, w_hat = random_states(rng, 200, spread=30.0)
    problem = ProblemConfig()
    tau_max = lambda w: 0.3 + 0.2 * np.abs(w[:, 1])
    # Negative excess in places, so the projection onto V_lb is exercised too.
    excess = lambda f: quadratic_value(f) - 90.0
    floored = FlooredValue(excess, problem=problem, tau_max=tau_max)
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    assert operator.knows_floor_of(floored)
    fast = operator(x, w_hat, floored)
    general = operator(x, w_hat, lambda f: floored(f))
    np.testing.assert_allclose(fast.value, general.value, rtol=1e-13)
    np.testing.assert_array_equal(fast.tau_star, general.tau_star)
    other_provider = BellmanOperator(problem=problem, tau_max=lambda w: 0.3 + 0.2 * np.abs(w[:, 1]))
    assert not other_provider.knows_floor_of(floored)


def test_q_is_the_segment_models_expectation_over_uniform_reference_errors():
    """The targets and the segment model (core.dp.reference_optimum.segment_closed_loop) are one MDP.

    Q(x, w_hat, tau; V) by the operator's Simpson rule equals the Monte-Carlo mean of what the
    segment model does over one interval, e_w ~ U(box): the discounted running cost of the held
    input on the exact flow, + S, + gamma^tau V at the end state with the same w_hat (the
    reference is not redrawn). Tradeoff weights (S = 0.01): there the decisions hinge on
    differences of Q of the order of S, so a model difference would matter.
    """
    from selftrig_ros.core.dynamics.model import control_law, interval_outcome

    problem = ProblemConfig(cost=CostParams(q=(1.0, 1.0, 1.0), r=(0.01, 0.01), sampling_cost=0.01, gamma=0.96))
    operator = BellmanOperator(problem=problem, tau_max=constant_tau_max(0.8338))
    states = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.3, -0.2, 0.4]])
    w_hat = np.array([1.0, 1.0])
    taus = np.array([0.01, 0.4, 0.8338])
    references = np.tile(w_hat, (states.shape[0], 1))
    q = operator.q_values(states, references, np.tile(taus, (states.shape[0], 1)), quadratic_value)[0]
    rng = np.random.default_rng(3)
    draws = 40_000
    half = np.asarray(problem.noise.e_w_half_width)
    for row, x in enumerate(states):
        for column, tau in enumerate(taus):
            e_w = rng.uniform(-1.0, 1.0, (draws, 2)) * half
            xs = np.tile(x, (draws, 1))
            ws = np.tile(w_hat, (draws, 1))
            running, end = interval_outcome(xs, control_law(xs, ws, problem.gains), ws - e_w, np.full(draws, tau),
                                            problem.cost)
            outcome = running + problem.cost.sampling_cost + problem.cost.gamma ** tau * quadratic_value(
                np.column_stack([end, ws]))
            standard_error = outcome.std() / np.sqrt(draws)
            assert abs(outcome.mean() - q[row, column]) < 4.0 * standard_error + 1e-6 * abs(q[row, column]), (x, tau)
