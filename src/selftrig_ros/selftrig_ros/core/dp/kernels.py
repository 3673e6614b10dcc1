"""Compiled (numba) twins of one trigger decision: AdpPolicy's rule on BellmanOperator's Q.

The numpy code stays the reference and serves every batch (training, the Bellman operator,
``AdpPolicy.intervals``). A decision evaluates it for one state over K intervals, M e_w nodes
and T + 1 time points, which in numpy is some ninety calls on arrays of a few hundred values,
each paying its call overhead; :func:`decide_interval` is the same decision in one call, with
the same formulas in the same order, equal to the reference up to rounding
(tests/test_decision_kernel.py). No ``fastmath``: it would license reassociation and the
results would drift from the reference.

Three parts, each the twin of one piece of the reference:

- the model side, :func:`interval_outcomes`: ``core.dynamics.model.interval_outcome`` on
  ``flow`` (chord form, angle-addition identities, the wrap to (-pi, pi]) and the C_x clip of
  ``BellmanOperator._q_chunk``;
- the value at the decision's reference, :func:`reference_values`: within one decision every
  successor has the same reference w_hat (and sampling cost S), so an approximator restricted to
  it is a function of the state alone, its constant inputs folded into the first layer's bias
  once per decision. ``at_reference`` of the mlp, quadratic_residual, polynomial and cost_bank approximators
  packs that restriction from views of their current parameters into a :class:`ReferenceValue`
  (plain arrays, so that one call evaluates any blend of members);
- the expectation over e_w (:func:`expected_q`) and AdpPolicy's rule (:func:`decide_interval`).

They live in one module on purpose: numba's cache of a function is invalidated by changes to
its own file only, so a kernel calling kernels of another file would keep running their old
code from the cache after an edit there.

Layout of a ReferenceValue of P members (member p blended with weight ``share``):

``kinds`` (P, 3) int64: kind (:data:`MLP`, :data:`QUADRATIC_RESIDUAL`, :data:`POLYNOMIAL` or :data:`GRID`),
hidden units H_p (a polynomial's terms), quadratics A_p (the knots of nonzero weight; 0 for an
MLP; a polynomial's global terms, the first A_p of its H_p, which the window does not multiply).

``reals`` (P, 14) float64, by the column names below: SHARE; BOX_LOW / BOX_HIGH (3 each): the
MLP's normaliser centre and inverse half width of (x1, x2, x3), the quadratic_residual's domain
box of (x1, x2, x3); OUTPUT_SUM (sum of the output weights, numpy's pairwise sum as
base.tanh_layer has it), OUTPUT_BIAS; then per kind: MLP: POSITION_SCALE, WARP (the asinh
position warp; scale 0 = linear), OUTPUT_OFFSET, OUTPUT_SCALE; quadratic_residual:
RADIUS_SQUARED, HEADING_SQUARED, RADIUS, HEADING_INPUT, RESIDUAL_SCALE; polynomial: BOX_LOW /
BOX_HIGH, RADIUS_SQUARED, HEADING_SQUARED; grid: GRID_N1, GRID_N2, GRID_N3 (nodes per axis),
GRID_HALF_WIDTH.

``hidden`` (P, H, 5): per hidden unit twice the first-layer weights of x1, x2, x3 (normalised),
twice the bias with the constant inputs folded in, twice the output weight (rows past H_p
unused): tanh(a) w = w - 2 w / (exp(2 a) + 1), and doubling is exact in floating point. A
polynomial's rows are its terms: the exponents of (x1, x2, sin x3, 1 - cos x3) and the coefficient.
A grid's rows, read row-major as one flat sequence, are its x1, x2 and x3 axes and then its node
values in GridSpec.nodes order (H_p rows of five).

``quadratics`` (P, A, 22): per quadratic its knot weight, constant, linear term (4) and lower
triangular factor (4 x 4, row-major; the upper triangle is not read), reference slopes folded in.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit


# --------------------------------------------------------------------------------------------
# The model side
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# The value at one reference
# --------------------------------------------------------------------------------------------

MLP, QUADRATIC_RESIDUAL, POLYNOMIAL, GRID = 0, 1, 2, 3
SHARE, BOX_LOW, BOX_HIGH, OUTPUT_SUM, OUTPUT_BIAS = 0, 1, 4, 7, 8
POSITION_SCALE, WARP, OUTPUT_OFFSET, OUTPUT_SCALE = 9, 10, 11, 12
RADIUS_SQUARED, HEADING_SQUARED, RADIUS, HEADING_INPUT, RESIDUAL_SCALE = 9, 10, 11, 12, 13
GRID_N1, GRID_N2, GRID_N3, GRID_HALF_WIDTH = 9, 10, 11, 12
REALS = 14
HIDDEN_COLUMNS = 5
QUADRATIC_COLUMNS = 22


class ReferenceValue(NamedTuple):
    """A value function at one reference (and S), packed for the kernels (layout: module docstring)."""

    kinds: np.ndarray
    reals: np.ndarray
    hidden: np.ndarray
    quadratics: np.ndarray

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """Values at states (R, 3) -> (R,), cost units."""
        return reference_values(np.ascontiguousarray(states, dtype=np.float64), *self)


def blend(parts: list[tuple[float, ReferenceValue]]) -> ReferenceValue:
    """sum_p share_p part_p as one ReferenceValue (members padded to the largest H and A)."""
    members = sum(part.kinds.shape[0] for _, part in parts)
    packed = ReferenceValue(np.zeros((members, 3), dtype=np.int64), np.zeros((members, REALS)),
                            np.zeros((members, max(part.hidden.shape[1] for _, part in parts), HIDDEN_COLUMNS)),
                            np.zeros((members, max(part.quadratics.shape[1] for _, part in parts), QUADRATIC_COLUMNS)))
    row = 0
    for share, part in parts:
        _copy_into(*packed, row, *part, share)
        row += part.kinds.shape[0]
    return packed


@njit(cache=True)
def _copy_into(kinds, reals, hidden, quadratics, row, part_kinds, part_reals, part_hidden, part_quadratics, share):
    """The members of a packed part into rows row, row + 1, ... of another, their shares times ``share``."""
    # Element loops: numba compiles them several times faster than slice assignments.
    for p in range(part_kinds.shape[0]):
        for c in range(3):
            kinds[row + p, c] = part_kinds[p, c]
        for c in range(REALS):
            reals[row + p, c] = part_reals[p, c]
        reals[row + p, SHARE] = share * part_reals[p, SHARE]
        for j in range(part_hidden.shape[1]):
            for c in range(HIDDEN_COLUMNS):
                hidden[row + p, j, c] = part_hidden[p, j, c]
        for a in range(part_quadratics.shape[1]):
            for c in range(QUADRATIC_COLUMNS):
                quadratics[row + p, a, c] = part_quadratics[p, a, c]


def member(kind: int, reals: np.ndarray, weight: np.ndarray, bias: np.ndarray, output_weight: np.ndarray,
           output_bias: np.ndarray, constant_inputs: np.ndarray, quadratics: tuple = ()) -> ReferenceValue:
    """A ReferenceValue of one member of share 1, from views of its parameters.

    Parameters
    ----------
    kind : MLP or QUADRATIC_RESIDUAL; reals : (14,) the member's row of ``reals`` but for SHARE,
        OUTPUT_SUM and OUTPUT_BIAS, filled here (its settings, the same every decision).
    weight : (H, D) first layer on (x1, x2, x3, constant inputs); bias, output_weight : (H,);
        output_bias : (1,); constant_inputs : (D - 3,) the normalised reference (and S) inputs.
    quadratics : () or (knot weights (A,), constants (A,), linear terms (A, 4), factors (A, 4, 4)).
    """
    parts = quadratics or _NO_QUADRATICS
    return ReferenceValue(*_member(kind, reals, weight, bias, output_weight, float(output_weight.sum()),
                                   float(output_bias[0]), constant_inputs, *parts))


_NO_QUADRATICS = (np.empty(0), np.empty(0), np.empty((0, 4)), np.empty((0, 4, 4)))


@njit(cache=True)
def _member(kind, reals, weight, bias, output_weight, output_sum, output_bias, constant_inputs, knot_weights,
            constants, linears, factors):
    units, count = weight.shape[0], knot_weights.shape[0]
    kinds = np.empty((1, 3), dtype=np.int64)
    kinds[0, 0], kinds[0, 1], kinds[0, 2] = kind, units, count
    row = reals.copy().reshape(1, REALS)
    row[0, SHARE], row[0, OUTPUT_SUM], row[0, OUTPUT_BIAS] = 1.0, output_sum, output_bias
    hidden = np.empty((1, units, HIDDEN_COLUMNS))
    for j in range(units):
        folded = bias[j]  # the constant inputs' share of the activation, once per decision
        for c in range(constant_inputs.shape[0]):
            folded += weight[j, 3 + c] * constant_inputs[c]
        for c in range(3):
            hidden[0, j, c] = 2.0 * weight[j, c]
        hidden[0, j, 3], hidden[0, j, 4] = 2.0 * folded, 2.0 * output_weight[j]
    quadratics = np.zeros((1, count, QUADRATIC_COLUMNS))
    for a in range(count):
        quadratics[0, a, 0], quadratics[0, a, 1] = knot_weights[a], constants[a]
        for r in range(4):
            quadratics[0, a, 2 + r] = linears[a, r]
            for c in range(4):
                quadratics[0, a, 6 + 4 * r + c] = factors[a, r, c]
    return kinds, row, hidden, quadratics


@njit(cache=True)
def _tanh_layer(z1, z2, z3, hidden, units, output_sum):
    """base.tanh_layer of one row whose inputs past the first three are folded into the bias
    (``hidden`` doubled: the activation is 2 a)."""
    excess = 0.0
    for j in range(units):
        doubled = z1 * hidden[j, 0] + z2 * hidden[j, 1] + z3 * hidden[j, 2] + hidden[j, 3]
        excess += hidden[j, 4] / (math.exp(doubled) + 1.0)
    return output_sum - excess


@njit(cache=True)
def _unit_clip(z):
    return min(max(z, -1.0), 1.0)


@njit(cache=True)
def _mlp_value(x1, x2, x3, reals, hidden, units):
    """MLPApproximator.predict of one state: normalise (with the optional warp), clip, net."""
    if reals[POSITION_SCALE] > 0:
        z1 = math.asinh(x1 / reals[POSITION_SCALE]) / reals[WARP]
        z2 = math.asinh(x2 / reals[POSITION_SCALE]) / reals[WARP]
    else:
        z1 = (x1 - reals[BOX_LOW]) * reals[BOX_HIGH]
        z2 = (x2 - reals[BOX_LOW + 1]) * reals[BOX_HIGH + 1]
    z3 = (x3 - reals[BOX_LOW + 2]) * reals[BOX_HIGH + 2]
    raw = _tanh_layer(_unit_clip(z1), _unit_clip(z2), _unit_clip(z3), hidden, units, reals[OUTPUT_SUM]) + reals[OUTPUT_BIAS]
    return reals[OUTPUT_OFFSET] + reals[OUTPUT_SCALE] * raw


@njit(cache=True)
def _quadratic_residual_value(x1, x2, x3, reals, hidden, units, quadratics, count):
    """QuadraticResidualApproximator.predict of one state: clip to the box, quadratics, windowed residual."""
    x1 = min(max(x1, reals[BOX_LOW]), reals[BOX_HIGH])
    x2 = min(max(x2, reals[BOX_LOW + 1]), reals[BOX_HIGH + 1])
    x3 = min(max(x3, reals[BOX_LOW + 2]), reals[BOX_HIGH + 2])
    cos_3, sin_3 = math.cos(x3), math.sin(x3)
    phi = (x1, x2, sin_3, 1.0 - cos_3)
    value = 0.0
    for a in range(count):
        linear = 0.0
        for r in range(4):
            linear += phi[r] * quadratics[a, 2 + r]
        square = 0.0
        for c in range(4):
            image = 0.0
            for r in range(c, 4):  # the factor is lower triangular
                image += phi[r] * quadratics[a, 6 + 4 * r + c]
            square += image * image
        value += quadratics[a, 0] * (quadratics[a, 1] + linear + square)
    distance = (x1 * x1 + x2 * x2) / reals[RADIUS_SQUARED] + 2.0 * (1.0 - cos_3) / reals[HEADING_SQUARED]
    window = max(1.0 - distance, 0.0) ** 3
    if window > 0:  # beyond the window the value is the quadratic exactly
        raw = _tanh_layer(x1 / reals[RADIUS], x2 / reals[RADIUS], sin_3 * reals[HEADING_INPUT], hidden, units,
                          reals[OUTPUT_SUM])
        value += window * reals[RESIDUAL_SCALE] * (raw + reals[OUTPUT_BIAS])
    return value


def polynomial_member(reals: np.ndarray, exponents: np.ndarray, coefficients: np.ndarray,
                      global_terms: int) -> ReferenceValue:
    """A ReferenceValue of one polynomial member of share 1: ``reals`` (14,) its row but for
    SHARE, ``exponents`` (F, 4) and ``coefficients`` (F,) its terms, the first ``global_terms``
    of them not windowed (approximators.polynomial)."""
    count = exponents.shape[0]
    kinds = np.array([[POLYNOMIAL, count, global_terms]], dtype=np.int64)
    row = reals.copy().reshape(1, REALS)
    row[0, SHARE] = 1.0
    hidden = np.empty((1, count, HIDDEN_COLUMNS))
    hidden[0, :, :4] = exponents
    hidden[0, :, 4] = coefficients
    return ReferenceValue(kinds, row, hidden, np.zeros((1, 0, QUADRATIC_COLUMNS)))


@njit(cache=True)
def _power(base, exponent):
    """base ** exponent for a small whole exponent held as a float, by repeated products."""
    value = 1.0
    for _ in range(int(exponent)):
        value *= base
    return value


@njit(cache=True)
def _polynomial_value(x1, x2, x3, reals, terms, count, global_terms):
    """PolynomialApproximator.predict of one state: clip to the box, the global terms, the
    windowed ones (the window's formula is quadratic_residual's)."""
    x1 = min(max(x1, reals[BOX_LOW]), reals[BOX_HIGH])
    x2 = min(max(x2, reals[BOX_LOW + 1]), reals[BOX_HIGH + 1])
    x3 = min(max(x3, reals[BOX_LOW + 2]), reals[BOX_HIGH + 2])
    phi_4 = 1.0 - math.cos(x3)
    phi_3 = math.sin(x3)
    distance = (x1 * x1 + x2 * x2) / reals[RADIUS_SQUARED] + 2.0 * phi_4 / reals[HEADING_SQUARED]
    window = max(1.0 - distance, 0.0) ** 3
    far, near = 0.0, 0.0
    for j in range(count if window > 0 else global_terms):
        term = terms[j, 4] * _power(x1, terms[j, 0]) * _power(x2, terms[j, 1]) * _power(phi_3, terms[j, 2]) \
            * _power(phi_4, terms[j, 3])
        if j < global_terms:
            far += term
        else:
            near += term
    return far + window * near


def grid_member(axes: tuple[np.ndarray, np.ndarray, np.ndarray], half_width: float,
                values: np.ndarray) -> ReferenceValue:
    """A ReferenceValue of one grid member of share 1 (approximators.grid_value): the axes of
    its GridSpec, the (x1, x2) half width [m] and the node values (n1 n2 n3,) in nodes order."""
    flat = np.concatenate([*axes, values])
    rows = -(-flat.size // HIDDEN_COLUMNS)
    hidden = np.zeros((1, rows, HIDDEN_COLUMNS))
    hidden.reshape(-1)[:flat.size] = flat
    reals = np.zeros((1, REALS))
    reals[0, SHARE] = 1.0
    reals[0, GRID_N1], reals[0, GRID_N2], reals[0, GRID_N3] = (axis.size for axis in axes)
    reals[0, GRID_HALF_WIDTH] = half_width
    return ReferenceValue(np.array([[GRID, rows, 0]], dtype=np.int64), reals, hidden,
                          np.zeros((1, 0, QUADRATIC_COLUMNS)))


@njit(cache=True)
def _flat(hidden, index):
    """Entry ``index`` of ``hidden`` (H, 5) read row-major."""
    return hidden[index // HIDDEN_COLUMNS, index % HIDDEN_COLUMNS]


@njit(cache=True)
def _cell(hidden, start, count, value):
    """grid._cell on the axis hidden[start:start + count] (flat): (i, t) with value in
    [axis[i], axis[i + 1]], i clipped to [0, count - 2], t = (value - axis[i]) / (axis[i + 1] - axis[i])."""
    low, high = 0, count  # np.searchsorted(axis, value, side="right"): the first entry > value
    while low < high:
        middle = (low + high) // 2
        if _flat(hidden, start + middle) <= value:
            low = middle + 1
        else:
            high = middle
    index = min(max(low - 1, 0), count - 2)
    left = _flat(hidden, start + index)
    return index, (value - left) / (_flat(hidden, start + index + 1) - left)


@njit(cache=True)
def _grid_value(x1, x2, x3, reals, hidden):
    """GridValueFunction of one state (grid.multilinear_stencil: x1, x2 clipped to the box, x3
    wrapped, on the periodic axis whose first cell runs from the node at pi less 2 pi)."""
    n1, n2, n3 = int(reals[GRID_N1]), int(reals[GRID_N2]), int(reals[GRID_N3])
    b = reals[GRID_HALF_WIDTH]
    i1, t1 = _cell(hidden, 0, n1, min(max(x1, -b), b))
    i2, t2 = _cell(hidden, n1, n2, min(max(x2, -b), b))
    heading = wrap_angle(x3)
    start3 = n1 + n2
    first, last = _flat(hidden, start3), _flat(hidden, start3 + n3 - 1)
    if heading < first:  # the cell between the node at pi (as -pi) and the first node
        c3, t3 = 0, (heading - (last - _TWO_PI)) / (first - (last - _TWO_PI))
    else:
        c3, t3 = _cell(hidden, start3, n3, heading)
        c3 += 1
    i3, j3 = (c3 - 1) % n3, c3 % n3
    values = start3 + n3
    value = 0.0
    for a1, w1 in ((i1, 1.0 - t1), (i1 + 1, t1)):
        for a2, w2 in ((i2, 1.0 - t2), (i2 + 1, t2)):
            for a3, w3 in ((i3, 1.0 - t3), (j3, t3)):
                value += w1 * w2 * w3 * _flat(hidden, values + (a1 * n2 + a2) * n3 + a3)
    return value


@njit(cache=True)
def reference_values(states, kinds, reals, hidden, quadratics):
    """The packed value (module docstring) at states (R, 3) -> (R,), cost units:
    sum over members of share * member (from 0, in member order, as CostBankApproximator.predict)."""
    values = np.zeros(states.shape[0])
    for p in range(kinds.shape[0]):
        kind, units, count = kinds[p, 0], kinds[p, 1], kinds[p, 2]
        member_reals, member_hidden, member_quadratics = reals[p], hidden[p], quadratics[p]
        share = member_reals[SHARE]
        for i in range(states.shape[0]):
            if kind == MLP:
                value = _mlp_value(states[i, 0], states[i, 1], states[i, 2], member_reals, member_hidden, units)
            elif kind == POLYNOMIAL:
                value = _polynomial_value(states[i, 0], states[i, 1], states[i, 2], member_reals, member_hidden,
                                          units, count)
            elif kind == GRID:
                value = _grid_value(states[i, 0], states[i, 1], states[i, 2], member_reals, member_hidden)
            else:
                value = _quadratic_residual_value(states[i, 0], states[i, 1], states[i, 2], member_reals,
                                                  member_hidden, units, member_quadratics, count)
            values[i] += share * value
    return values


# --------------------------------------------------------------------------------------------
# The decision
# --------------------------------------------------------------------------------------------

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
