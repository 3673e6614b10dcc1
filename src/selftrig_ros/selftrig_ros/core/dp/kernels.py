"""Compiled (numba) twin of one trigger decision: AdpPolicy's rule on BellmanOperator's Q.

For one state: the coarse grid on [tau_min, tau_max], Q on it (core.dynamics.kernels for the
model side, core.dp.approximators.kernels for the value at the decision's reference, then the
expectation over e_w as ``BellmanOperator._q_chunk`` has it), the fine grid in the bracket
around the coarse minimum, Q there, and the best of both: ``AdpPolicy.intervals`` for one row
in one call, equal to it up to rounding (tests/test_decision_kernel.py). No ``fastmath``, for
the same reason as core.dynamics.kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from selftrig_ros.core.dp.approximators.kernels import reference_values
from selftrig_ros.core.dynamics.kernels import interval_outcomes


@njit(cache=True)
def expected_q(running, values, value_floor, floored, sampling_cost, discount, e_w_weights):
    """Q (K,) = sum_m w_m (running + S + discount * V_next) with V_next projected onto V >= V_lb.

    Parameters
    ----------
    running : (K, M) running costs of the intervals at the e_w nodes (cost units).
    values : (K * M,) the value function or, ``floored``, its excess over V_lb at the successors.
    value_floor : V_lb(w_hat) (cost units).
    floored : V_next = V_lb + max(excess, 0) (the operator knows the floor) or max(V, V_lb).
    sampling_cost : S (cost units); discount : (K,) factor on V per interval; e_w_weights : (M,).
    """
    intervals, nodes = running.shape
    q = np.empty(intervals)
    for k in range(intervals):
        total = 0.0
        for m in range(nodes):
            value = values[k * nodes + m]
            v_next = value_floor + max(value, 0.0) if floored else max(value, value_floor)
            total += (running[k, m] + sampling_cost + discount[k] * v_next) * e_w_weights[m]
        q[k] = total
    return q


@njit(cache=True)
def _q_curve(taus, x, u, w_hat, model, value, projection):
    """(Q (K,), clipped successors) at intervals (K,): BellmanOperator.q_values for one row."""
    e_w, e_w_weights, time_points, unit_weights, state_weights, input_weights, rate, x_half_width = model
    value_offset, value_floor, floored, sampling_cost, transmission_discount = projection
    kinds, reals, hidden, quadratics = value
    running, successors, clipped = interval_outcomes(x, u, w_hat, e_w, taus, time_points, unit_weights,
                                                     state_weights, input_weights, rate, x_half_width)
    values = reference_values(successors, kinds, reals, hidden, quadratics)
    for i in range(values.shape[0]):
        values[i] = value_offset + values[i]
    discount = np.empty(taus.shape[0])
    for k in range(taus.shape[0]):  # BellmanOperator.discount: gamma^tau (smdp, rate log gamma) or gamma
        discount[k] = transmission_discount * math.exp(rate * taus[k])
    return expected_q(running, values, value_floor, floored, sampling_cost, discount, e_w_weights), clipped


@njit(cache=True)
def _first_minimum(q):
    """np.argmin of a finite (K,)."""
    best = 0
    for k in range(1, q.shape[0]):
        if q[k] < q[best]:
            best = k
    return best


@njit(cache=True)
def decide_interval(x, u, w_hat, lower, upper, coarse_fractions, fine_fractions, model, value, projection):
    """AdpPolicy's interval for one state.

    Parameters
    ----------
    x : (3,) state estimate; u : (2,) held input; w_hat : (2,) transmitted reference.
    lower, upper : tau_min and tau_max at w_hat [s].
    coarse_fractions : (K,) the coarse grid on [0, 1]; fine_fractions : (F,) the fine one inside the bracket.
    model : (e_w (M, 2), e_w weights (M,), time points (T + 1,), unit weights (T,), Q diagonal (3,),
        R diagonal (2,), discount rate [1/s] (log gamma for smdp, else 0), C_x half width [m]).
    value : the ReferenceValue arrays (kinds, reals, hidden, quadratics) of V or of its excess.
    projection : (value offset added to ``value`` (V_lb when the FlooredValue's floor is not the
        operator's, else 0), V_lb(w_hat), whether ``value`` is the excess over V_lb, S,
        per-transmission discount factor (gamma, or 1 for smdp)).

    Returns
    -------
    tau [s], Q(tau), successors clipped to C_x over both grids.
    """
    coarse = _grid(lower, upper, coarse_fractions)
    q_coarse, clipped_coarse = _q_curve(coarse, x, u, w_hat, model, value, projection)
    best = _first_minimum(q_coarse)
    fine = _grid(coarse[max(best - 1, 0)], coarse[min(best + 1, coarse.shape[0] - 1)], fine_fractions)
    q_fine, clipped_fine = _q_curve(fine, x, u, w_hat, model, value, projection)
    best_fine = _first_minimum(q_fine)
    # np.argmin over (coarse, fine): a tie goes to the coarse point.
    if q_fine[best_fine] < q_coarse[best]:
        return fine[best_fine], q_fine[best_fine], clipped_coarse + clipped_fine
    return coarse[best], q_coarse[best], clipped_coarse + clipped_fine


@njit(cache=True)
def _grid(low, high, fractions):
    """low + (high - low) * fractions, as AdpPolicy forms its grids (element loops: numba
    compiles them several times faster than array expressions)."""
    grid = np.empty(fractions.shape[0])
    for k in range(fractions.shape[0]):
        grid[k] = low + (high - low) * fractions[k]
    return grid
