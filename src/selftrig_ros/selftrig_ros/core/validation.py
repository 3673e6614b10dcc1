"""Input validation at the edges of the core: configuration numbers, arrays of states,
reference inputs, intervals."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from selftrig_ros.core.errors import ConfigError, ConfigTypeError, InvalidInputError, ShapeError


def finite_number(name: str, value: Any, *, above: float | None = None, at_least: float | None = None,
                  below: float | None = None, at_most: float | None = None) -> float:
    """``value`` as a float: a real number (int, float or numpy scalar, not a bool), finite, inside the bounds given.

    The one validator of configuration numbers (settings dataclasses, problem blocks, tau_max
    specs). ``above``/``below`` are strict bounds, ``at_least``/``at_most`` inclusive ones.

    Raises
    ------
    ConfigTypeError
        When ``value`` is not a real number.
    ConfigError
        When it is not finite or lies outside the bounds; the message names ``name``, the bounds
        and the value, e.g. "lr must be a finite number > 0, got -1".
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigTypeError(f"{name} must be a number, got {value!r}")
    bounds = [(above, ">", lambda v, b: v > b), (at_least, ">=", lambda v, b: v >= b),
              (below, "<", lambda v, b: v < b), (at_most, "<=", lambda v, b: v <= b)]
    if not math.isfinite(value) or not all(holds(value, bound) for bound, _, holds in bounds if bound is not None):
        wanted = " and ".join(f"{symbol} {bound:g}" for bound, symbol, _ in bounds if bound is not None)
        raise ConfigError(f"{name} must be a finite number{' ' + wanted if wanted else ''}, got {value!r}")
    return float(value)


def as_batch(values, width: int, name: str) -> np.ndarray:
    """Return ``values`` as a finite float64 array of shape (N, width).

    A single row of shape (width,) is promoted to (1, width).

    Raises
    ------
    ShapeError
        When the array is not (width,) or (N, width).
    InvalidInputError
        When an entry is NaN or infinite; the message names the first offending row.
    """
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric, got {values!r}") from exc
    if array.ndim == 1 and array.shape[0] == width:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != width:
        raise ShapeError(f"{name} must have shape (N, {width}) or ({width},), got {array.shape}")
    # One reduction decides the common case; the sum of finite entries can still overflow, so
    # only a non-finite sum pays for the row-wise search.
    if not np.isfinite(array.sum()):
        finite = np.isfinite(array).all(axis=1)
        if not finite.all():
            row = int(np.flatnonzero(~finite)[0])
            raise InvalidInputError(f"{name} has a non-finite entry at row {row}: {array[row].tolist()}")
    return array


def as_intervals(tau, count: int, name: str = "tau") -> np.ndarray:
    """Return ``tau`` as a finite, strictly positive float64 vector of length ``count``.

    A scalar is broadcast to every row.
    """
    try:
        array = np.asarray(tau, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric, got {tau!r}") from exc
    if array.ndim == 0:
        array = np.full(count, float(array))
    if array.shape != (count,):
        raise ShapeError(f"{name} must be a scalar or have shape ({count},), got {array.shape}")
    bad = ~np.isfinite(array) | (array < 0.0)
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(f"{name} must be finite and >= 0, got {array[index]!r} at index {index}")
    return array


def check_bounds(lower, upper, name: str = "tau") -> None:
    """Reject interval bounds that are non-positive, non-finite or inverted."""
    lower_arr = np.asarray(lower, dtype=np.float64)
    upper_arr = np.asarray(upper, dtype=np.float64)
    if not (np.isfinite(lower_arr).all() and np.isfinite(upper_arr).all()):
        raise InvalidInputError(f"{name} bounds must be finite, got [{lower!r}, {upper!r}]")
    if (lower_arr <= 0.0).any():
        raise InvalidInputError(f"{name}_min must be > 0, got {lower!r}")
    if (upper_arr < lower_arr).any():
        raise InvalidInputError(f"{name} bounds are inverted: {name}_min={lower!r} > {name}_max={upper!r}")
