"""Realized cost of one recorded or simulated run, from sampled trajectories alone.

    J = integral_{t_0}^{T} d(t) (x'Qx + u'Ru) dt + sum_i S d(t_i)

with the discount d(t) = gamma^(t - t_0) per second (``discounting="smdp"``, docs/design.md 1.1) or
d(t) = gamma^(i(t)) per transmission (``"per_transmission"``, eq. (5)), where i(t) is the index of
the interval containing t (0 before the second transmission). The integral is the trapezoid rule
on the given samples; u is whatever the caller holds at each sample (zero-order hold).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selftrig_ros.core.config import CostParams
from selftrig_ros.core.errors import InvalidInputError, ShapeError
from selftrig_ros.core.validation import as_batch


@dataclass(frozen=True)
class RealizedCost:
    """Cost summary of one run.

    Attributes
    ----------
    discounted_cost : J = tracking_cost + sampling_cost.
    tracking_cost : discounted integral of x'Qx + u'Ru [cost units].
    sampling_cost : sum of S times the discount at each transmission.
    transmissions : number of transmissions M.
    duration : T - t_0 [s].
    transmission_rate : M / duration [1/s].
    tau_min, tau_median, tau_mean, tau_max : statistics of successive transmission-time
        differences [s]; NaN with fewer than two transmissions.
    max_error_norm : max_k ||x_k|| over the samples (x3 in rad counted like metres).
    """

    discounted_cost: float
    tracking_cost: float
    sampling_cost: float
    transmissions: int
    duration: float
    transmission_rate: float
    tau_min: float
    tau_median: float
    tau_mean: float
    tau_max: float
    max_error_norm: float


def realized_cost(times, errors, inputs, transmission_times, cost: CostParams) -> RealizedCost:
    """Realized discounted cost of sampled trajectories; t_0 = ``times[0]``.

    Parameters
    ----------
    times : (K,) strictly increasing sample times [s], K >= 2.
    errors : (K, 3) tracking errors x at ``times`` (x1, x2 [m], x3 [rad]).
    inputs : (K, 2) inputs u = (v [m/s], w [rad/s]) applied at ``times``.
    transmission_times : (M,) non-decreasing transmission instants t_i [s] in [times[0], times[-1]].
    cost : weights Q = diag(q), R = diag(r), S = sampling_cost, gamma and the discounting mode.

    Raises
    ------
    ShapeError
        When the arrays do not have the documented shapes or lengths disagree.
    InvalidInputError
        When a value is non-finite, ``times`` is not strictly increasing, or a transmission lies
        outside the sampled window or out of order (the first offending value is named).
    """
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.shape[0] < 2:
        raise ShapeError(f"times must have shape (K,) with K >= 2, got {times.shape}")
    if not np.isfinite(times).all():
        raise InvalidInputError("times must be finite")
    steps = np.diff(times)
    if (steps <= 0).any():
        index = int(np.argmax(steps <= 0))
        raise InvalidInputError(f"times must be strictly increasing: times[{index + 1}]="
                                f"{float(times[index + 1])!r} <= times[{index}]={float(times[index])!r}")
    errors = as_batch(errors, 3, "errors")
    inputs = as_batch(inputs, 2, "inputs")
    if errors.shape[0] != times.shape[0] or inputs.shape[0] != times.shape[0]:
        raise ShapeError(f"times, errors and inputs need the same length, got {times.shape[0]}, "
                         f"{errors.shape[0]}, {inputs.shape[0]}")
    transmissions = _transmission_times(transmission_times, times[0], times[-1])

    stage = errors**2 @ np.asarray(cost.q) + inputs**2 @ np.asarray(cost.r)
    if cost.discounting == "smdp":
        weight = np.exp(cost.log_gamma * (times - times[0]))
        sampling_weight = np.exp(cost.log_gamma * (transmissions - times[0]))
    else:
        # Interval index i(t): transmissions at or before t, minus the one that opens interval 0.
        interval = np.maximum(np.searchsorted(transmissions, times, side="right") - 1, 0)
        weight = np.exp(cost.log_gamma * interval)
        sampling_weight = np.exp(cost.log_gamma * np.arange(transmissions.shape[0]))
    integrand = weight * stage
    tracking = float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * steps))
    sampling = float(cost.sampling_cost * np.sum(sampling_weight))

    duration = float(times[-1] - times[0])
    taus = np.diff(transmissions)
    has_taus = taus.shape[0] > 0
    return RealizedCost(
        discounted_cost=tracking + sampling,
        tracking_cost=tracking,
        sampling_cost=sampling,
        transmissions=int(transmissions.shape[0]),
        duration=duration,
        transmission_rate=transmissions.shape[0] / duration,
        tau_min=float(taus.min()) if has_taus else float("nan"),
        tau_median=float(np.median(taus)) if has_taus else float("nan"),
        tau_mean=float(taus.mean()) if has_taus else float("nan"),
        tau_max=float(taus.max()) if has_taus else float("nan"),
        max_error_norm=float(np.linalg.norm(errors, axis=1).max()),
    )


def _transmission_times(values, start: float, end: float) -> np.ndarray:
    transmissions = np.asarray(values, dtype=np.float64).reshape(-1) if np.size(values) else np.zeros(0)
    if np.ndim(values) > 1:
        raise ShapeError(f"transmission_times must have shape (M,), got {np.shape(values)}")
    if not np.isfinite(transmissions).all():
        raise InvalidInputError("transmission_times must be finite")
    outside = (transmissions < start) | (transmissions > end)
    if outside.any():
        raise InvalidInputError(f"transmission time {float(transmissions[np.argmax(outside)])!r} lies outside "
                                f"the sampled window [{float(start)!r}, {float(end)!r}]")
    if (np.diff(transmissions) < 0).any():
        index = int(np.argmax(np.diff(transmissions) < 0))
        raise InvalidInputError(f"transmission_times must be non-decreasing: t[{index + 1}]="
                                f"{float(transmissions[index + 1])!r} < t[{index}]={float(transmissions[index])!r}")
    return transmissions


def hold_last(event_times, values, query_times, initial) -> np.ndarray:
    """Zero-order hold: the latest of ``values`` whose event time is <= each query time.

    Parameters
    ----------
    event_times : (E,) non-decreasing event times [s] (e.g. cmd_vel stamps).
    values : (E, D) value set at each event.
    query_times : (K,) times to evaluate at [s].
    initial : (D,) value held before the first event.

    Returns
    -------
    (K, D) held values.

    Raises
    ------
    ShapeError, InvalidInputError
        On mismatched shapes, non-finite values or decreasing event times.
    """
    event_times = np.asarray(event_times, dtype=np.float64).reshape(-1)
    initial = np.asarray(initial, dtype=np.float64).reshape(-1)
    values = as_batch(values, initial.size, "values") if event_times.size else np.zeros((0, initial.size))
    query_times = np.asarray(query_times, dtype=np.float64).reshape(-1)
    if values.shape[0] != event_times.size:
        raise ShapeError(f"values need one row per event time, got {values.shape[0]} rows for {event_times.size}")
    if not (np.isfinite(event_times).all() and np.isfinite(query_times).all() and np.isfinite(initial).all()):
        raise InvalidInputError("event times, query times and the initial value must be finite")
    if (np.diff(event_times) < 0).any():
        raise InvalidInputError("event_times must be non-decreasing")
    index = np.searchsorted(event_times, query_times, side="right") - 1
    table = np.vstack([initial[None, :], values])
    return table[index + 1]
