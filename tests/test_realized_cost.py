"""Realized cost from sampled trajectories: closed forms, convergence, validation."""

import math

import numpy as np
import pytest

from selftrig_ros.core.config import CostParams
from selftrig_ros.core.errors import InvalidInputError, ShapeError
from selftrig_ros.core.evaluation.realized_cost import realized_cost

X = np.array([0.5, -0.2, 0.3])
U = np.array([1.0, 0.4])
COST = CostParams()


def constant_run(duration: float, step: float, t0: float = 0.0):
    times = t0 + np.linspace(0.0, duration, int(round(duration / step)) + 1)
    return times, np.tile(X, (times.size, 1)), np.tile(U, (times.size, 1))


def stage_value(cost: CostParams) -> float:
    return float(X**2 @ np.asarray(cost.q) + U**2 @ np.asarray(cost.r))


def test_constant_error_and_input_match_closed_form():
    duration = 10.0
    times, errors, inputs = constant_run(duration, 1e-3, t0=3.0)
    transmissions = 3.0 + np.array([0.0, 0.5, 2.0, 7.25])
    result = realized_cost(times, errors, inputs, transmissions, COST)

    log_gamma = math.log(COST.gamma)
    expected_tracking = stage_value(COST) * (math.exp(log_gamma * duration) - 1.0) / log_gamma
    expected_sampling = COST.sampling_cost * np.exp(log_gamma * (transmissions - 3.0)).sum()
    assert result.tracking_cost == pytest.approx(expected_tracking, rel=1e-7)
    assert result.sampling_cost == pytest.approx(expected_sampling, rel=1e-12)
    assert result.discounted_cost == pytest.approx(expected_tracking + expected_sampling, rel=1e-7)
    assert result.transmissions == 4
    assert result.duration == pytest.approx(duration)
    assert result.transmission_rate == pytest.approx(0.4)
    assert (result.tau_min, result.tau_max) == pytest.approx((0.5, 5.25))
    assert result.tau_median == pytest.approx(1.5)
    assert result.tau_mean == pytest.approx(7.25 / 3)
    assert result.max_error_norm == pytest.approx(np.linalg.norm(X))


def test_halving_the_step_converges_at_second_order():
    duration = 5.0
    log_gamma = math.log(COST.gamma)
    exact = stage_value(COST) * (math.exp(log_gamma * duration) - 1.0) / log_gamma
    errors_by_step = []
    for step in (0.5, 0.25, 0.125, 0.0625):
        times, errors, inputs = constant_run(duration, step)
        errors_by_step.append(abs(realized_cost(times, errors, inputs, [], COST).tracking_cost - exact))
    ratios = np.array(errors_by_step[:-1]) / np.array(errors_by_step[1:])
    # Trapezoid rule on a smooth integrand: the error shrinks by 4 per halving.
    assert ratios == pytest.approx(4.0, rel=0.02)


def test_time_varying_error_matches_quadrature_of_the_exact_integrand():
    # x1 = sin t, others 0, u = 0: integral of gamma^t q1 sin^2 t on a fine grid vs. closed form.
    duration = 4.0
    times = np.linspace(0.0, duration, 40001)
    errors = np.stack([np.sin(times), np.zeros_like(times), np.zeros_like(times)], axis=1)
    result = realized_cost(times, errors, np.zeros((times.size, 2)), [], COST)
    a = math.log(COST.gamma)
    # integral_0^T e^{a t} sin^2 t dt = [e^{at}/2 (1/a - (a cos 2t + 2 sin 2t)/(a^2 + 4))]_0^T
    def antiderivative(t):
        return math.exp(a * t) / 2 * (1 / a - (a * math.cos(2 * t) + 2 * math.sin(2 * t)) / (a * a + 4))
    expected = COST.q[0] * (antiderivative(duration) - antiderivative(0.0))
    assert result.tracking_cost == pytest.approx(expected, rel=1e-7)
    assert result.transmissions == 0 and math.isnan(result.tau_mean)


def test_per_transmission_discounting_weights_each_interval_by_gamma_to_its_index():
    cost = CostParams(discounting="per_transmission")
    times, errors, inputs = constant_run(3.0, 1e-4)
    transmissions = np.array([0.0, 1.0, 2.0])
    result = realized_cost(times, errors, inputs, transmissions, cost)
    g = cost.gamma
    assert result.tracking_cost == pytest.approx(stage_value(cost) * (1 + g + g * g), rel=1e-3)
    assert result.sampling_cost == pytest.approx(cost.sampling_cost * (1 + g + g * g))


@pytest.mark.parametrize(
    ("times", "transmissions", "error", "match"),
    [
        ([0.0, 1.0, 1.0], [], InvalidInputError, "strictly increasing"),
        ([0.0], [], ShapeError, "K >= 2"),
        ([0.0, 1.0, 2.0], [2.5], InvalidInputError, "2.5 lies outside"),
        ([0.0, 1.0, 2.0], [1.0, 0.5], InvalidInputError, "non-decreasing"),
        ([0.0, 1.0, float("nan")], [], InvalidInputError, "finite"),
    ],
)
def test_invalid_inputs_are_rejected_with_the_offending_value(times, transmissions, error, match):
    k = len(times)
    with pytest.raises(error, match=match):
        realized_cost(times, np.zeros((k, 3)), np.zeros((k, 2)), transmissions, COST)


def test_length_mismatch_is_a_shape_error():
    with pytest.raises(ShapeError, match="same length"):
        realized_cost([0.0, 1.0, 2.0], np.zeros((2, 3)), np.zeros((3, 2)), [], COST)


def test_hold_last_holds_the_latest_event_and_the_initial_value_before_the_first():
    from selftrig_ros.core.evaluation.realized_cost import hold_last

    held = hold_last([1.0, 2.0], [[10.0, 1.0], [20.0, 2.0]], [0.5, 1.0, 1.5, 2.0, 9.0], [0.0, 0.0])
    np.testing.assert_array_equal(held[:, 0], [0.0, 10.0, 10.0, 20.0, 20.0])
    assert hold_last([], np.zeros((0, 2)), [0.0, 1.0], [3.0, 4.0]).tolist() == [[3.0, 4.0], [3.0, 4.0]]
    with pytest.raises(InvalidInputError, match="non-decreasing"):
        hold_last([2.0, 1.0], [[0.0], [1.0]], [0.0], [0.0])
