"""Compiled (numba) value evaluation at one reference: the value side of a trigger decision.

Within one decision every successor row has the same reference w_hat (and sampling cost S), so
an approximator restricted to it is a function of the state (x1, x2, x3) alone: its constant
inputs are folded into the first layer's bias once per decision. ``at_reference`` of the
approximators packs that restriction into a :class:`ReferenceValue` (plain arrays, so that one
compiled decision can evaluate any blend of members, core.dp.kernels); :func:`reference_values`
evaluates it. The numpy ``predict`` stays the reference; the kernels follow its formulas row by
row and agree to rounding (tests/test_decision_kernel.py). No ``fastmath``, for the same reason
as core.dynamics.kernels.

Layout of a ReferenceValue of P members (member p blended with weight ``share``):

``kinds`` (P, 3) int64: kind (:data:`MLP` or :data:`QUADRATIC_RESIDUAL`), hidden units H_p,
quadratics A_p (the knots of nonzero weight; 0 for an MLP).

``reals`` (P, 14) float64, by the column names below: SHARE; BOX_LOW / BOX_HIGH (3 each): the
MLP's normaliser centre and inverse half width of (x1, x2, x3), the quadratic_residual's domain
box of (x1, x2, x3); OUTPUT_SUM (sum of the output weights, numpy's pairwise sum as
base.tanh_layer has it), OUTPUT_BIAS; then per kind: MLP: POSITION_SCALE, WARP (the asinh
position warp; scale 0 = linear), OUTPUT_OFFSET, OUTPUT_SCALE; quadratic_residual:
RADIUS_SQUARED, HEADING_SQUARED, RADIUS, HEADING_INPUT, RESIDUAL_SCALE.

``hidden`` (P, H, 5): per hidden unit the first-layer weights of x1, x2, x3 (normalised), the
bias with the constant inputs folded in, the output weight (rows past H_p unused).

``quadratics`` (P, A, 22): per quadratic its knot weight, constant, linear term (4) and lower
triangular factor (4 x 4, row-major; the upper triangle is not read), reference slopes folded in.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

MLP, QUADRATIC_RESIDUAL = 0, 1
SHARE, BOX_LOW, BOX_HIGH, OUTPUT_SUM, OUTPUT_BIAS = 0, 1, 4, 7, 8
POSITION_SCALE, WARP, OUTPUT_OFFSET, OUTPUT_SCALE = 9, 10, 11, 12
RADIUS_SQUARED, HEADING_SQUARED, RADIUS, HEADING_INPUT, RESIDUAL_SCALE = 9, 10, 11, 12, 13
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
        hidden[0, j, 0], hidden[0, j, 1], hidden[0, j, 2] = weight[j, 0], weight[j, 1], weight[j, 2]
        folded = bias[j]  # the constant inputs' share of the activation, once per decision
        for c in range(constant_inputs.shape[0]):
            folded += weight[j, 3 + c] * constant_inputs[c]
        hidden[0, j, 3], hidden[0, j, 4] = folded, output_weight[j]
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
    """base.tanh_layer of one row whose inputs past the first three are folded into the bias."""
    excess = 0.0
    for j in range(units):
        activation = z1 * hidden[j, 0] + z2 * hidden[j, 1] + z3 * hidden[j, 2] + hidden[j, 3]
        excess += 2.0 / (math.exp(2.0 * activation) + 1.0) * hidden[j, 4]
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


@njit(cache=True)
def reference_values(states, kinds, reals, hidden, quadratics):
    """The packed value (module docstring) at states (R, 3) -> (R,), cost units:
    sum over members of share * member (from 0, in member order, as CostBankApproximator.predict)."""
    values = np.zeros(states.shape[0])
    for p in range(kinds.shape[0]):
        share = reals[p, SHARE]
        for i in range(states.shape[0]):
            if kinds[p, 0] == MLP:
                value = _mlp_value(states[i, 0], states[i, 1], states[i, 2], reals[p], hidden[p], kinds[p, 1])
            else:
                value = _quadratic_residual_value(states[i, 0], states[i, 1], states[i, 2], reals[p], hidden[p],
                                                  kinds[p, 1], quadratics[p], kinds[p, 2])
            values[i] += share * value
    return values
