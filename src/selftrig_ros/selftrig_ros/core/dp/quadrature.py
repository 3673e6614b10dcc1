"""Quadrature over the e_w box and batched bounded minimisation over tau (docs/design.md 1.4)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from selftrig_ros.core.errors import ConfigError

INV_PHI = (np.sqrt(5.0) - 1.0) / 2.0  # 1/golden ratio


def simpson_rule(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Composite Simpson nodes and weights on [-1, 1] normalised to a mean (weights sum to 1).

    ``points`` must be odd and >= 3 (3 is the classic 1-4-1 rule).
    """
    if points < 3 or points % 2 == 0:
        raise ConfigError(f"Simpson rule needs an odd number >= 3 of points, got {points!r}")
    nodes = np.linspace(-1.0, 1.0, points)
    weights = np.ones(points)
    weights[1:-1:2] = 4.0
    weights[2:-1:2] = 2.0
    return nodes, weights / weights.sum()


def tensor_expectation_rule(half_widths, points: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Simpson rule for E over U(prod_d [-a_d, a_d]).

    Returns
    -------
    nodes : (points**D, D) array of e_w values.
    weights : (points**D,) array summing to 1.
    """
    half_widths = np.asarray(half_widths, dtype=np.float64)
    unit_nodes, unit_weights = simpson_rule(points)
    grids = np.meshgrid(*[unit_nodes * a for a in half_widths], indexing="ij")
    weight_grids = np.meshgrid(*[unit_weights] * half_widths.size, indexing="ij")
    nodes = np.stack([g.ravel() for g in grids], axis=1)
    weights = np.prod(np.stack([w.ravel() for w in weight_grids], axis=1), axis=1)
    return nodes, weights


def golden_section_minimize(
    objective: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Batched golden-section search: every entry of ``lower``/``upper`` is its own bracket.

    Parameters
    ----------
    objective : maps an array of points shaped like ``lower`` to objective values (same shape).
    lower, upper : brackets, any shape, lower <= upper.
    iterations : number of bracket reductions (each shrinks it by 1/phi ~ 0.618).

    Returns
    -------
    argmin, minimum : arrays shaped like ``lower``: the better of the two final interior
    points (callers that start from a grid keep the grid's best too).
    """
    a = np.asarray(lower, dtype=np.float64).copy()
    b = np.asarray(upper, dtype=np.float64).copy()
    c = b - INV_PHI * (b - a)
    d = a + INV_PHI * (b - a)
    fc, fd = objective(c), objective(d)
    for _ in range(iterations):
        left = fc < fd  # minimum lies in [a, d]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        new_c = b - INV_PHI * (b - a)
        new_d = a + INV_PHI * (b - a)
        # Reuse the surviving interior point; evaluate one new point per bracket.
        probe = np.where(left, new_c, new_d)
        f_probe = objective(probe)
        c, fc, d, fd = (
            np.where(left, new_c, d),
            np.where(left, f_probe, fd),
            np.where(left, c, new_d),
            np.where(left, fc, f_probe),
        )
    candidates = np.stack([c, d], axis=-1)
    values = np.stack([fc, fd], axis=-1)
    best = np.argmin(values, axis=-1)[..., None]
    return np.take_along_axis(candidates, best, -1)[..., 0], np.take_along_axis(values, best, -1)[..., 0]
