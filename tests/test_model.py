"""Oracle tests of the exact model: closed-form flow vs RK4, stage cost vs fine quadrature."""

import numpy as np
import pytest

from selftrig_ros.core.config import CostParams, Gains
from selftrig_ros.core.dynamics.model import (
    control_law,
    error_derivative,
    flow,
    interval_outcome,
    tracking_error,
    wrap_angle,
)


def rk4_flow(x, u, w_true, tau, steps=4000):
    """Classic RK4 on the error ODE with the angle left unwrapped, wrapped at the end."""
    state = x.copy()
    h = (tau / steps)[:, None]
    for _ in range(steps):
        k1 = error_derivative(state, u, w_true)
        k2 = error_derivative(state + 0.5 * h * k1, u, w_true)
        k3 = error_derivative(state + 0.5 * h * k2, u, w_true)
        k4 = error_derivative(state + h * k3, u, w_true)
        state = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    state[:, 2] = wrap_angle(state[:, 2])
    return state


def random_batch(rng, n):
    x = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-np.pi, np.pi, n)])
    w_hat = np.column_stack([rng.uniform(0.2, 2.4, n), rng.uniform(-0.2, 2.4, n)])
    u = control_law(x, w_hat, Gains())
    w_true = w_hat - rng.uniform(-0.3, 0.3, (n, 2))
    tau = rng.uniform(0.05, 1.5, n)
    return x, u, w_true, tau


def test_flow_matches_rk4_on_random_batch():
    rng = np.random.default_rng(1)
    x, u, w_true, tau = random_batch(rng, 64)
    np.testing.assert_allclose(flow(x, u, w_true, tau), rk4_flow(x, u, w_true, tau), atol=1e-9, rtol=0)


def test_flow_matches_rk4_when_turn_rates_vanish_and_tau_is_tiny():
    rng = np.random.default_rng(2)
    x, u, w_true, tau = random_batch(rng, 32)
    u[:16, 1] = rng.choice([0.0, 1e-12, -1e-9, 1e-7], 16)
    w_true[8:24, 1] = rng.choice([0.0, 1e-12, -1e-9, 1e-7], 16)
    tau[24:] = rng.choice([1e-12, 1e-9, 1e-6, 1e-4], 8)
    np.testing.assert_allclose(flow(x, u, w_true, tau), rk4_flow(x, u, w_true, tau), atol=1e-9, rtol=0)


def test_flow_at_zero_time_is_identity_and_agrees_with_world_frame_motion():
    rng = np.random.default_rng(3)
    x, u, w_true, tau = random_batch(rng, 16)
    np.testing.assert_allclose(flow(x, u, w_true, np.zeros(16)), x, atol=1e-15)
    # Integrate both robots in the world frame and recompute the error with eq. (17).
    pose1 = np.zeros((16, 3))
    pose2 = np.column_stack([x[:, 0], x[:, 1], x[:, 2]])
    def unicycle(pose, vel, t):
        th = pose[:, 2] + vel[:, 1] * t
        return np.column_stack([
            pose[:, 0] + vel[:, 0] / vel[:, 1] * (np.sin(th) - np.sin(pose[:, 2])),
            pose[:, 1] - vel[:, 0] / vel[:, 1] * (np.cos(th) - np.cos(pose[:, 2])),
            th,
        ])
    expected = tracking_error(unicycle(pose1, u, tau), unicycle(pose2, w_true, tau))
    np.testing.assert_allclose(flow(x, u, w_true, tau), expected, atol=1e-9)


def test_stage_cost_gauss_legendre_matches_fine_simpson():
    rng = np.random.default_rng(4)
    x, u, w_true, tau = random_batch(rng, 256)
    # The wrapped heading makes x3^2 kink where x3 crosses +-pi; compare on smooth intervals.
    end_heading = x[:, 2] + (w_true[:, 1] - u[:, 1]) * tau
    smooth = np.abs(end_heading) < np.pi
    assert smooth.sum() >= 32
    x, u, w_true, tau = x[smooth], u[smooth], w_true[smooth], tau[smooth]
    cost = CostParams()
    fine = interval_outcome(x, u, w_true, tau, cost, order=64)[0]
    # Composite Simpson on a fine grid of the exact flow is an independent check of Gauss-Legendre.
    grid = np.linspace(0.0, 1.0, 2001)
    times = tau[:, None] * grid[None, :]
    states = flow(x, u, w_true, times)
    integrand = (np.einsum("nkd,d->nk", states**2, np.asarray(cost.q)) + ((u**2) @ np.asarray(cost.r))[:, None])
    integrand *= cost.gamma ** times
    simpson_weights = np.ones_like(grid)
    simpson_weights[1:-1:2] = 4
    simpson_weights[2:-1:2] = 2
    simpson = tau * (integrand @ simpson_weights) / (3 * (grid.size - 1))
    np.testing.assert_allclose(fine, simpson, rtol=1e-10)
    np.testing.assert_allclose(interval_outcome(x, u, w_true, tau, cost, order=8)[0], fine, rtol=1e-7)


def test_control_law_is_finite_at_zero_heading_error():
    u = control_law(np.array([[1.0, -1.0, 0.0]]), np.array([[1.0, 1.0]]), Gains())
    np.testing.assert_allclose(u, [[1.0 + 1.5, 1.0 - 1.2]])


@pytest.mark.parametrize("angle, expected", [(np.pi, np.pi), (-np.pi, np.pi), (3 * np.pi, np.pi), (0.5, 0.5)])
def test_wrap_angle_range(angle, expected):
    assert wrap_angle(np.array(angle)) == pytest.approx(expected)


def test_wrap_angle_agrees_with_atan2_on_a_wide_range():
    rng = np.random.default_rng(7)
    angle = np.concatenate([rng.uniform(-200.0, 200.0, 20000), np.pi * np.arange(-41, 42), np.nextafter(np.pi, 4.0) * np.arange(-9, 10)])
    wrapped = wrap_angle(angle)
    assert np.all(wrapped > -np.pi) and np.all(wrapped <= np.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angle), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angle), atol=1e-12)
