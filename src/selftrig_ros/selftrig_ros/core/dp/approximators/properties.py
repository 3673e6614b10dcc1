"""The paper's Desired Properties (i)-(iii) of one update (Sec. III-D)."""

from __future__ import annotations

import math

import numpy as np

from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ShapeError
from selftrig_ros.core.dp.approximators.base import ValueApproximator, _Normaliser, _WIDTH, _positive_int
from selftrig_ros.core.validation import finite_number

# --------------------------------------------------------------------------------------------
# Desired Properties (paper Sec. III-D)
# --------------------------------------------------------------------------------------------

def _overshoot(values: np.ndarray) -> float:
    """How far values[0..-1] leave the interval spanned by their two ends (>= 0)."""
    low, high = min(values[0], values[-1]), max(values[0], values[-1])
    return float(max(0.0, values.max() - high, low - values.min()))


def desired_properties(
    before: ValueApproximator,
    after: ValueApproximator,
    point: np.ndarray,
    target: float,
    *,
    domain: Domain,
    rng: np.random.Generator,
    n_directions: int = 16,
    n_samples: int = 4096,
    n_segment_points: int = 65,
    tol: float | None = None,
) -> dict:
    """Measure Desired Properties (i)-(iii) of one update ``before`` -> ``after`` fitted at ``point``.

    All distances are Euclidean in the normalised box [-1, 1]^5 (diameter 2 sqrt(5) ~ 4.47).
    The change is D(x) = after(x) - before(x); a change counts where |D| > ``tol``
    (default: 1e-3 |D(x')|, floored at 1e-12 max(1, |target|), i.e. changes below 0.1 % of the
    update at x' count as none).

    Parameters
    ----------
    before, after : ValueApproximator
        V^i and V^{i+1} (same domain).
    point : (5,) array
        The updated state x' (features; clipped to the domain).
    target : float
        (M V^i)(x'), the value fitted at x'.
    rng : numpy.random.Generator
        Draws the Monte-Carlo sample and the segment directions.
    n_directions : int
        Random directions (uniform on the sphere) of segments from x' to the domain boundary.
    n_samples : int
        Uniform Monte-Carlo points in the domain for the support fraction.
    n_segment_points : int
        Evenly spaced points per segment, x' included.

    Returns
    -------
    dict
        ``accuracy`` (i): |after(x') - target|; ``accuracy_before``: |before(x') - target|;
        ``change_at_point``: D(x'); ``tol``;
        ``support_fraction`` (ii): fraction of the Monte-Carlo points with |D| > tol (an
        estimate of the changed share of the domain volume); ``support_radius_mc``: largest
        distance from x' of such a point (0 if none);
        ``support_radius``: largest, over directions, distance from x' to c, the first segment
        point after the last one with |D| > tol (the support boundary along that direction, or
        the domain boundary); ``support_reaches_boundary``: fraction of directions along which
        |D| > tol still holds at the domain boundary;
        ``overshoot`` (iii), literal eq. (14): max over directions of how far after() on the
        segment [x', c] leaves [min, max] of after(x') and after(c), cost units;
        ``change_overshoot``: the same for D (isolates the update from the shape of before());
        ``overshoot_relative``, ``change_overshoot_relative``: both divided by |D(x')|
        (inf when D(x') = 0 and there is overshoot, 0 when there is none).
    """
    normaliser = _Normaliser(domain)
    centre = normaliser.normalise(point)
    if centre.shape[0] != 1:
        raise ShapeError(f"point must be one feature row of shape (5,), got {np.shape(point)}")
    target = finite_number("target", target)
    for name, count in (("n_directions", n_directions), ("n_samples", n_samples),
                        ("n_segment_points", n_segment_points)):
        _positive_int(name, count, 2 if name == "n_segment_points" else 1)
    at_point = normaliser.denormalise(centre)
    value_after, value_before = float(after.predict(at_point)[0]), float(before.predict(at_point)[0])
    change_at_point = value_after - value_before
    if tol is None:
        tol = max(1e-3 * abs(change_at_point), 1e-12 * max(1.0, abs(target)))
    tol = finite_number("tol", tol, above=0)

    samples = normaliser.denormalise(rng.uniform(-1.0, 1.0, (n_samples, _WIDTH)))
    changed = np.abs(after.predict(samples) - before.predict(samples)) > tol
    distances = np.linalg.norm(normaliser.normalise(samples) - centre, axis=1)

    directions = rng.normal(size=(n_directions, _WIDTH))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        to_wall = np.where(directions > 0, (1.0 - centre) / directions,
                           np.where(directions < 0, (-1.0 - centre) / directions, np.inf))
    lengths = to_wall.min(axis=1)  # (n_directions,) distance from x' to the box boundary
    steps = np.linspace(0.0, 1.0, n_segment_points)
    offsets = lengths[:, None, None] * steps[None, :, None] * directions[:, None, :]
    segment_z = np.clip(centre[None] + offsets, -1.0, 1.0).reshape(-1, _WIDTH)
    segment_x = normaliser.denormalise(segment_z)
    after_seg = after.predict(segment_x).reshape(n_directions, n_segment_points)
    change_seg = after_seg - before.predict(segment_x).reshape(n_directions, n_segment_points)

    radius, overshoot, change_overshoot, reaches = 0.0, 0.0, 0.0, 0
    for direction in range(n_directions):
        active = np.flatnonzero(np.abs(change_seg[direction]) > tol)
        last = int(active[-1]) if active.size else 0
        boundary = min(last + 1, n_segment_points - 1)
        reaches += int(active.size > 0 and last == n_segment_points - 1)
        radius = max(radius, float(lengths[direction] * steps[boundary]))
        overshoot = max(overshoot, _overshoot(after_seg[direction, :boundary + 1]))
        change_overshoot = max(change_overshoot, _overshoot(change_seg[direction, :boundary + 1]))

    def relative(value: float) -> float:
        if value == 0.0:
            return 0.0
        return value / abs(change_at_point) if change_at_point != 0.0 else math.inf

    return {
        "accuracy": abs(value_after - target),
        "accuracy_before": abs(value_before - target),
        "change_at_point": change_at_point,
        "tol": tol,
        "support_fraction": float(np.mean(changed)),
        "support_radius_mc": float(distances[changed].max()) if changed.any() else 0.0,
        "support_radius": radius,
        "support_reaches_boundary": reaches / n_directions,
        "overshoot": overshoot,
        "change_overshoot": change_overshoot,
        "overshoot_relative": relative(overshoot),
        "change_overshoot_relative": relative(change_overshoot),
        "n_directions": n_directions,
        "n_samples": n_samples,
        "n_segment_points": n_segment_points,
    }
