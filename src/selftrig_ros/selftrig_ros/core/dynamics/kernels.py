"""Compiled (numba) twin of the model's hot path for one state: the model side of a trigger decision.

:func:`~selftrig_ros.core.dynamics.model.interval_outcome` on :func:`~selftrig_ros.core.dynamics.model.flow`
stays the reference and serves every batch (training, the Bellman operator). A decision evaluates
them for one state over K intervals, M e_w nodes and T + 1 time points, which in numpy is some
forty calls on arrays of a few hundred values, each paying its call overhead; here they are one
call with the same formulas in the same order (chord form, angle-addition identities, the wrap to
(-pi, pi]), so the two agree to rounding (tests/test_decision_kernel.py). No ``fastmath``: it
would license reassociation and the results would drift from the reference.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi
_INVERSE_TWO_PI = 1.0 / _TWO_PI


@njit(cache=True)
def wrap_angle(angle: float) -> float:
    """:func:`selftrig_ros.core.dynamics.model.wrap_angle` of one angle [rad] -> (-pi, pi]."""
    wrapped = angle - _TWO_PI * math.ceil((angle - math.pi) * _INVERSE_TWO_PI)
    if wrapped <= -math.pi:
        wrapped += _TWO_PI
    return min(wrapped, math.pi)


@njit(cache=True)
def _sin_over(sin_z: float, z: float) -> float:
    """sin(z) / z from sin(z), 1 at z == 0 (model._sin_over)."""
    return sin_z / z if z != 0.0 else 1.0


@njit(cache=True)
def interval_outcomes(x, u, w_hat, e_w, taus, time_points, unit_weights, state_weights, input_weights,
                      discount_rate, x_half_width):
    """Running costs and clipped successors of one state for every interval and e_w node.

    What ``BellmanOperator._q_chunk`` computes for one state before it evaluates the value:
    :func:`~selftrig_ros.core.dynamics.model.interval_outcome` with the true reference
    w_hat - e_w, then the end states' positions clipped to C_x.

    Parameters
    ----------
    x : (3,) error at the start of the intervals (m, m, rad).
    u : (2,) held input (v [m/s], w [rad/s]).
    w_hat : (2,) transmitted reference (v_r [m/s], w_r [rad/s]).
    e_w : (M, 2) reference errors of the expectation rule (true reference = w_hat - e_w).
    taus : (K,) intervals [s].
    time_points : (T + 1,) Gauss-Legendre nodes on [0, 1] followed by 1 (model._time_points).
    unit_weights : (T,) their weights.
    state_weights, input_weights : (3,), (2,) diagonals of Q and R.
    discount_rate : log gamma per second (smdp) or 0 (per transmission) [1/s].
    x_half_width : half width of C_x [m].

    Returns
    -------
    running : (K, M) discounted running costs, the sampling cost not included.
    successors : (K * M, 3) end states, row k * M + m, positions clipped to C_x.
    clipped : number of successor rows that were clipped.
    """
    intervals, nodes, steps = taus.shape[0], e_w.shape[0], unit_weights.shape[0]
    running = np.empty((intervals, nodes))
    successors = np.empty((intervals * nodes, 3))
    clipped = 0
    cos_3, sin_3 = math.cos(x[2]), math.sin(x[2])
    input_cost = u[0] * u[0] * input_weights[0] + u[1] * u[1] * input_weights[1]
    # R1's arc and the discount depend on (interval, time point) only, R2's turn on the e_w node's
    # w_r only: a tensor rule has few distinct ones, and each node reads the first of its w_r.
    turn_of = np.empty(nodes, dtype=np.int64)
    for m in range(nodes):
        turn_of[m] = m
        for first in range(m):
            if e_w[first, 1] == e_w[m, 1]:
                turn_of[m] = first
                break
    times = np.empty(steps + 1)
    cos_h, sin_h = np.empty(steps + 1), np.empty(steps + 1)
    chord = np.empty(steps + 1)
    discount = np.empty(steps)
    cos_hr, sin_hr = np.empty((nodes, steps + 1)), np.empty((nodes, steps + 1))
    for k in range(intervals):
        for j in range(steps + 1):
            t = taus[k] * time_points[j]
            half_turn = 0.5 * u[1] * t
            times[j] = t
            sin_h[j], cos_h[j] = math.sin(half_turn), math.cos(half_turn)
            chord[j] = u[0] * t * _sin_over(sin_h[j], half_turn)
            if j < steps:
                discount[j] = math.exp(discount_rate * t)
            for m in range(nodes):
                if turn_of[m] == m:
                    half_turn_ref = 0.5 * (w_hat[1] - e_w[m, 1]) * t
                    sin_hr[m, j], cos_hr[m, j] = math.sin(half_turn_ref), math.cos(half_turn_ref)
        for m in range(nodes):
            v_r, w_r = w_hat[0] - e_w[m, 0], w_hat[1] - e_w[m, 1]
            turn = turn_of[m]
            integral = 0.0
            for j in range(steps + 1):
                t = times[j]
                chord_ref = v_r * t * _sin_over(sin_hr[turn, j], 0.5 * w_r * t)
                px = x[0] + chord_ref * (cos_3 * cos_hr[turn, j] - sin_3 * sin_hr[turn, j]) - chord[j] * cos_h[j]
                py = x[1] + chord_ref * (sin_3 * cos_hr[turn, j] + cos_3 * sin_hr[turn, j]) - chord[j] * sin_h[j]
                cos_turn = 1.0 - 2.0 * sin_h[j] * sin_h[j]
                sin_turn = 2.0 * sin_h[j] * cos_h[j]
                e1 = cos_turn * px + sin_turn * py
                e2 = cos_turn * py - sin_turn * px
                e3 = wrap_angle(x[2] + (w_r - u[1]) * t)
                if j < steps:
                    state_cost = e1 * e1 * state_weights[0] + e2 * e2 * state_weights[1] + e3 * e3 * state_weights[2]
                    integral += (state_cost + input_cost) * discount[j] * unit_weights[j]
                else:
                    row = k * nodes + m
                    if abs(e1) > x_half_width or abs(e2) > x_half_width:
                        clipped += 1
                    successors[row, 0] = min(max(e1, -x_half_width), x_half_width)
                    successors[row, 1] = min(max(e2, -x_half_width), x_half_width)
                    successors[row, 2] = e3
            running[k, m] = taus[k] * integral
    return running, successors, clipped
