"""Compiled (numba) value evaluation at one reference: the value side of a trigger decision.

Within one decision every successor row has the same reference w_hat (and sampling cost S), so
an approximator restricted to it is a function of the state (x1, x2, x3) alone: its constant
inputs are folded into the first layer's bias once per decision (``at_reference`` of
:class:`~.mlp.MLPApproximator` and :class:`~.quadratic_residual.QuadraticResidualApproximator`,
which pass these kernels views of their current parameters). The numpy ``predict`` stays the
reference; these kernels follow its formulas row by row and agree to rounding
(tests/test_decision_kernel.py). No ``fastmath``, for the same reason as core.dynamics.kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _tanh_layer(z1, z2, z3, weight, bias, output_weight, output_sum):
    """base.tanh_layer of one row whose inputs past the first three are folded into ``bias``.

    weight (H, 3) columns of the three state inputs, bias (H,), output_weight (H,),
    output_sum = output_weight.sum() (numpy's pairwise sum, as tanh_layer has it).
    """
    excess = 0.0
    for j in range(bias.shape[0]):
        activation = z1 * weight[j, 0] + z2 * weight[j, 1] + z3 * weight[j, 2] + bias[j]
        excess += 2.0 / (math.exp(2.0 * activation) + 1.0) * output_weight[j]
    return output_sum - excess


@njit(cache=True)
def _unit_clip(z: float) -> float:
    return min(max(z, -1.0), 1.0)


@njit(cache=True)
def mlp_values(states, centre, inverse_half, position_scale, warp, weight, bias, output_weight, output_sum,
               output_bias, output_offset, output_scale):
    """MLPApproximator.predict at states (R, 3) of one reference -> (R,) cost units.

    centre, inverse_half : (3,) the normaliser's map of (x1, x2, x3); position_scale, warp : the
    asinh position warp (position_scale 0 = linear); weight (H, 3), bias (H,) with the constant
    inputs folded in, output_weight (H,), output_sum, output_bias : the net; output_offset,
    output_scale : V = offset + scale * raw.
    """
    values = np.empty(states.shape[0])
    for i in range(states.shape[0]):
        if position_scale > 0:
            z1 = math.asinh(states[i, 0] / position_scale) / warp
            z2 = math.asinh(states[i, 1] / position_scale) / warp
        else:
            z1 = (states[i, 0] - centre[0]) * inverse_half[0]
            z2 = (states[i, 1] - centre[1]) * inverse_half[1]
        z3 = (states[i, 2] - centre[2]) * inverse_half[2]
        raw = _tanh_layer(_unit_clip(z1), _unit_clip(z2), _unit_clip(z3), weight, bias, output_weight,
                          output_sum) + output_bias
        values[i] = output_offset + output_scale * raw
    return values


@njit(cache=True)
def quadratic_residual_values(states, low, high, radius_squared, heading_squared, radius, heading_input,
                              constants, linears, factors, knot_weights, weight, bias, output_weight, output_sum,
                              output_bias, residual_scale):
    """QuadraticResidualApproximator.predict at states (R, 3) of one reference -> (R,) cost units.

    low, high : (3,) the domain box of (x1, x2, x3); radius_squared, heading_squared, radius :
    the window's rho^2, rho3^2, rho; heading_input : the residual's scale of sin x3. The
    quadratics of the reference's segment at its A knots of nonzero weight, reference slopes
    folded in: constants (A,), linears (A, 4), factors (A, 4, 4) lower triangular,
    knot_weights (A,). The residual net: weight (H, 3), bias (H,) with the constant inputs
    folded in, output_weight (H,), output_sum, output_bias, residual_scale.
    """
    values = np.empty(states.shape[0])
    phi = np.empty(4)
    for i in range(states.shape[0]):
        x1 = min(max(states[i, 0], low[0]), high[0])
        x2 = min(max(states[i, 1], low[1]), high[1])
        x3 = min(max(states[i, 2], low[2]), high[2])
        cos_3, sin_3 = math.cos(x3), math.sin(x3)
        phi[0], phi[1], phi[2], phi[3] = x1, x2, sin_3, 1.0 - cos_3
        value = 0.0
        for a in range(constants.shape[0]):
            linear = 0.0
            for r in range(4):
                linear += phi[r] * linears[a, r]
            square = 0.0
            for c in range(4):
                image = 0.0
                for r in range(c, 4):  # the factor is lower triangular
                    image += phi[r] * factors[a, r, c]
                square += image * image
            value += knot_weights[a] * (constants[a] + linear + square)
        window = max(1.0 - ((x1 * x1 + x2 * x2) / radius_squared + 2.0 * (1.0 - cos_3) / heading_squared), 0.0) ** 3
        if window > 0:  # beyond the window the value is the quadratic exactly
            raw = _tanh_layer(x1 / radius, x2 / radius, sin_3 * heading_input, weight, bias, output_weight, output_sum)
            value += window * residual_scale * (raw + output_bias)
        values[i] = value
    return values
