"""The warped tensor grid over the error (x1, x2, x3) and multilinear interpolation on it.

A grid value belongs to one constant transmitted reference (a segment model): the reference
optimum solves it (core.dp.reference_optimum), and the ``grid_value`` approximator carries one
into a model file as a cost bank's far field (core.dp.approximators.grid_value).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selftrig_ros.core.dynamics.model import wrap_angle
from selftrig_ros.core.errors import ConfigError, InvalidInputError
from selftrig_ros.core.validation import as_batch


@dataclass(frozen=True, kw_only=True)
class GridSpec:
    """Tensor grid over the error: x1, x2 on [-half_width, half_width], x3 periodic.

    shape : nodes along (x1, x2, x3).
    half_width : half side of the (x1, x2) box [m].
    position_scale : s [m]; 0 = uniform x1, x2 nodes, s > 0 = nodes uniform in asinh(x / s), so
        the spacing grows from about s dz at the origin to about half_width dz at the edge
        (dz = 2 asinh(half_width / s) / (n - 1)). The closed loop lives within a few tenths of
        a metre of the origin, where the choice of tau is decided by differences of V over a
        few centimetres; a uniform grid fine enough there is too large to solve.
    heading_scale : a; 0 = uniform x3 nodes, a > 0 = x3 = pi sinh(a u) / sinh(a) for u uniform
        in (-1, 1] (dense near x3 = 0, pi stays a node).

    x3 nodes lie in (-pi, pi] like every wrapped heading (the last node, pi, is also -pi; the
    control law is discontinuous there, so a node must carry the wrapped value). Interpolation
    is multilinear in (x1, x2, x3) between neighbouring nodes, whatever their spacing: weights
    stay non-negative and sum to 1, so the grid stays a local averager.
    """

    shape: tuple[int, int, int] = (41, 41, 32)
    half_width: float = 8.0
    position_scale: float = 0.0
    heading_scale: float = 0.0

    def __post_init__(self) -> None:
        shape = tuple(int(n) for n in self.shape)
        if len(shape) != 3 or shape[0] < 2 or shape[1] < 2 or shape[2] < 3:
            raise ConfigError(f"grid shape must be (n1 >= 2, n2 >= 2, n3 >= 3), got {self.shape!r}")
        for name in ("half_width", "position_scale", "heading_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0) or (name == "half_width" and value == 0):
                raise ConfigError(f"grid {name} must be a finite number {'> 0' if name == 'half_width' else '>= 0'}, "
                                  f"got {value!r}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "shape", shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def spacing(self) -> tuple[float, float, float]:
        """Smallest node spacing (dx1 [m], dx2 [m], dx3 [rad]) (at the origin on a warped grid)."""
        return tuple(float(np.min(np.diff(axis))) for axis in self.axes())  # type: ignore[return-value]

    @property
    def largest_spacing(self) -> tuple[float, float, float]:
        """Largest node spacing (dx1 [m], dx2 [m], dx3 [rad]) (at the edge on a warped grid)."""
        return tuple(float(np.max(np.diff(axis))) for axis in self.axes())  # type: ignore[return-value]

    def _position_axis(self, count: int) -> np.ndarray:
        b, s = self.half_width, self.position_scale
        if s == 0:
            return np.linspace(-b, b, count)
        return s * np.sinh(np.linspace(-1.0, 1.0, count) * math.asinh(b / s))

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n1, n2, n3 = self.shape
        u = -1.0 + np.arange(1, n3 + 1) * (2.0 / n3)
        a = self.heading_scale
        heading = math.pi * u if a == 0 else math.pi * np.sinh(a * u) / math.sinh(a)
        heading[-1] = math.pi
        return self._position_axis(n1), self._position_axis(n2), heading

    def nodes(self) -> np.ndarray:
        """(size, 3) node coordinates in C order (x1 slowest, x3 fastest)."""
        grids = np.meshgrid(*self.axes(), indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)

    def with_half_width(self, half_width: float) -> "GridSpec":
        """A grid with the same spacing over another box (node counts rounded to keep it; on a
        warped grid the same step in asinh(x / s), hence the same spacing at every |x|)."""
        n1, n2, n3 = self.shape
        s = self.position_scale
        scale = (math.asinh(half_width / s) / math.asinh(self.half_width / s)) if s else half_width / self.half_width
        return GridSpec(shape=(round((n1 - 1) * scale) + 1, round((n2 - 1) * scale) + 1, n3), half_width=half_width,
                        position_scale=s, heading_scale=self.heading_scale)

    def refined(self, factor: float) -> "GridSpec":
        """The same box and warps with every spacing divided by about ``factor`` (spacing studies)."""
        n1, n2, n3 = self.shape
        return GridSpec(shape=(round((n1 - 1) * factor) + 1, round((n2 - 1) * factor) + 1, round(n3 * factor)),
                        half_width=self.half_width, position_scale=self.position_scale,
                        heading_scale=self.heading_scale)


def _cell(axis: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index i of the cell [axis[i], axis[i + 1]] holding each value (clipped) and the fraction in it."""
    index = np.clip(np.searchsorted(axis, values, side="right") - 1, 0, axis.size - 2)
    low = axis[index]
    return index, (values - low) / (axis[index + 1] - low)


def multilinear_stencil(spec: GridSpec, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolation stencil of points on the grid: V(p) = sum_j weights[:, j] V[indices[:, j]].

    Parameters
    ----------
    points : (N, 3) errors; x1, x2 outside the box are clipped to it, x3 is wrapped
        (headings in (-pi, first node) interpolate between the node at pi, their periodic
        neighbour, and the first node).

    Returns
    -------
    indices : (N, 8) flat node indices; weights : (N, 8) non-negative, rows summing to 1;
    outside : (N,) bool, the rows that were clipped.
    """
    n1, n2, n3 = spec.shape
    axis1, axis2, axis3 = spec.axes()
    b = spec.half_width
    outside = (np.abs(points[:, :2]) > b).any(axis=1)
    i1, t1 = _cell(axis1, np.clip(points[:, 0], -b, b))
    i2, t2 = _cell(axis2, np.clip(points[:, 1], -b, b))
    # x3 on the periodic axis: node pi - 2 pi (= -pi) prepended, cells indexed from it.
    periodic = np.concatenate([[axis3[-1] - 2 * math.pi], axis3])
    c3, t3 = _cell(periodic, wrap_angle(points[:, 2]))
    i3 = (c3 - 1) % n3
    j3 = c3 % n3
    indices = np.empty((points.shape[0], 8), dtype=np.intp)
    weights = np.empty((points.shape[0], 8))
    column = 0
    for a1, w1 in ((i1, 1 - t1), (i1 + 1, t1)):
        for a2, w2 in ((i2, 1 - t2), (i2 + 1, t2)):
            for a3, w3 in ((i3, 1 - t3), (j3, t3)):
                indices[:, column] = (a1 * n2 + a2) * n3 + a3
                weights[:, column] = w1 * w2 * w3
                column += 1
    return indices, weights, outside


class GridValueFunction:
    """Multilinear interpolation of node values, usable as a Bellman ``value_fn``.

    Called with features (N, 5) = (x1, x2, x3, v_r, w_r) it ignores the reference columns (the
    grid belongs to one fixed reference); (N, 3) states are accepted too. It counts the queries
    and how many of them were clipped to the box (``queries``, ``clipped``).
    """

    def __init__(self, spec: GridSpec, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.size != spec.size or not np.isfinite(values).all():
            raise InvalidInputError(f"need {spec.size} finite node values for grid {spec.shape}, got {values.size}")
        self.spec = spec
        self.values = values
        self.queries = 0
        self.clipped = 0

    def __call__(self, features: np.ndarray) -> np.ndarray:
        features = np.asarray(features, dtype=np.float64)
        if features.ndim == 2 and features.shape[1] == 5:
            features = features[:, :3]
        states = as_batch(features, 3, "grid value features")
        indices, weights, outside = multilinear_stencil(self.spec, states)
        self.queries += states.shape[0]
        self.clipped += int(outside.sum())
        return np.einsum("nj,nj->n", weights, self.values[indices])
