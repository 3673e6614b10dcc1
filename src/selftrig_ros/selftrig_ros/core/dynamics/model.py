"""Unicycle tracking model of the case study (paper eqs. 16-18, docs/design.md 1.3).

State
-----
x = (x1, x2, x3): tracking error of the virtual robot R2 seen from robot R1's body frame,
x1 [m] forward, x2 [m] left, x3 [rad] heading error wrapped to (-pi, pi].

Inputs
------
u = (v, w): linear [m/s] and angular [rad/s] velocity of R1, held constant between
transmissions (zero-order hold). w_p = (v_r, w_r): true velocity of R2 over the interval.

Parameters
----------
Gains k1, k2, k3 of the tracking law (18); cost weights Q, R, sampling cost S, discount gamma.

Every function is batched: states have shape (N, 3), velocities (N, 2), intervals (N,).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from selftrig_ros.core.config import CostParams, Gains


_TWO_PI = 2.0 * np.pi


def wrap_angle(angle: ArrayLike) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    angle = np.asarray(angle, dtype=np.float64)
    # ceil((a - pi) / 2 pi) turns pi into 0 turns and -pi into -1, hence (-pi, pi]; np.mod
    # costs five times as much on the hot path. At odd multiples of pi rounding can land a few
    # ulp beyond either end: those are pi.
    wrapped = angle - _TWO_PI * np.ceil((angle - np.pi) * (1.0 / _TWO_PI))
    return np.minimum(np.where(wrapped <= -np.pi, wrapped + _TWO_PI, wrapped), np.pi)


def _sinc(z: np.ndarray) -> np.ndarray:
    """sin(z) / z with the removable singularity at 0 (numpy's sinc is normalised by pi and slower)."""
    return _sin_over(np.sin(z), z)


def tracking_error(pose_r1: np.ndarray, pose_r2: np.ndarray) -> np.ndarray:
    """Tracking error x of R2 relative to R1, eq. (17).

    x = Rot(theta_1)^T (p_2 - p_1),  x3 = wrap(theta_2 - theta_1).

    Parameters
    ----------
    pose_r1, pose_r2 : (N, 3) arrays of world poses (x [m], y [m], theta [rad]).

    Returns
    -------
    (N, 3) array.
    """
    pose_r1 = np.atleast_2d(pose_r1)
    pose_r2 = np.atleast_2d(pose_r2)
    dx = pose_r2[:, 0] - pose_r1[:, 0]
    dy = pose_r2[:, 1] - pose_r1[:, 1]
    cos_t, sin_t = np.cos(pose_r1[:, 2]), np.sin(pose_r1[:, 2])
    return np.stack(
        [cos_t * dx + sin_t * dy, -sin_t * dx + cos_t * dy, wrap_angle(pose_r2[:, 2] - pose_r1[:, 2])],
        axis=1,
    )


def control_law(x: np.ndarray, w_ref: np.ndarray, gains: Gains) -> np.ndarray:
    """Tracking law (18) of Kanayama-type controllers.

    v = v_r cos x3 + k1 x1
    w = w_r + k2 v_r (sin x3 / x3) x2 + k3 x3

    Parameters
    ----------
    x : (N, 3) tracking error (estimate, when used by the controller).
    w_ref : (N, 2) reference velocities (v_r, w_r) as known to the controller.

    Returns
    -------
    (N, 2) array of (v, w).
    """
    x1, x2, x3 = x[:, 0], x[:, 1], x[:, 2]
    v_r, w_r = w_ref[:, 0], w_ref[:, 1]
    v = v_r * np.cos(x3) + gains.k1 * x1
    w = w_r + gains.k2 * v_r * _sinc(x3) * x2 + gains.k3 * x3
    return np.stack([v, w], axis=1)


def arc_displacement(heading: np.ndarray, velocity: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Displacement of a unicycle moving with constant (v, w) for time t from ``heading``.

    d = v t sinc(w t / 2) (cos(heading + w t / 2), sin(heading + w t / 2))

    which equals (v/w (sin(th + w t) - sin th), -v/w (cos(th + w t) - cos th)) but has no
    cancellation as w -> 0 (the chord form via sum-to-product identities).

    Parameters
    ----------
    heading : (N,) initial heading [rad].
    velocity : (N, 2) constant (v, w).
    t : (N,) or broadcastable elapsed time [s].

    Returns
    -------
    (..., 2) displacement in the frame in which ``heading`` is measured.
    """
    v, w = velocity[..., 0], velocity[..., 1]
    half_turn = 0.5 * w * t
    chord = v * t * _sinc(half_turn)
    mid_heading = heading + half_turn
    return np.stack([chord * np.cos(mid_heading), chord * np.sin(mid_heading)], axis=-1)


def flow(x: np.ndarray, u: np.ndarray, w_true: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Exact tracking-error flow under zero-order hold (docs/design.md 1.3).

    Both robots move on circular arcs over the interval, so, with R1 at the origin of its
    initial body frame, R2 at (x1, x2) with heading x3,

        p(t)  = Rot(-w t) (p_err + d_2(t) - d_1(t))
        x3(t) = wrap(x3 + (w_r - w) t)

    where d_1 is R1's arc displacement (heading 0, input u) and d_2 R2's (heading x3, w_true).

    Parameters
    ----------
    x : (N, 3) error at the start of the interval.
    u : (N, 2) held input (v, w) of R1.
    w_true : (N, 2) true velocity (v_r, w_r) of R2 over the interval.
    t : (N,) elapsed times [s], or (N, K) for K time points per state.

    More generally x (..., 3), u (..., 2), w_true (..., 2) and t (...) broadcast against each
    other (without their component axis); a t with one axis more than the batch shape of x is
    the (N, K) case above. Broadcasting is how the Bellman operator avoids repeating per-state
    work over its intervals and e_w nodes.

    Returns
    -------
    (N, 3) error at time t, or (N, K, 3) for a (N, K) time array; in general the broadcast
    batch shape followed by 3.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.ndim == x.ndim:
        x, u, w_true = x[..., None, :], u[..., None, :], w_true[..., None, :]
    # Hot path of every Bellman backup: one sin/cos pair per robot and time point, the rest
    # by angle-addition identities (cos(w t) = 1 - 2 sin^2(w t / 2), sin(w t) = 2 sin cos).
    half_turn = 0.5 * u[..., 1] * t
    half_turn_ref = 0.5 * w_true[..., 1] * t
    cos_h, sin_h = np.cos(half_turn), np.sin(half_turn)
    cos_hr, sin_hr = np.cos(half_turn_ref), np.sin(half_turn_ref)
    chord = u[..., 0] * t * _sin_over(sin_h, half_turn)
    chord_ref = w_true[..., 0] * t * _sin_over(sin_hr, half_turn_ref)
    cos_3, sin_3 = np.cos(x[..., 2]), np.sin(x[..., 2])
    px = x[..., 0] + chord_ref * (cos_3 * cos_hr - sin_3 * sin_hr) - chord * cos_h
    py = x[..., 1] + chord_ref * (sin_3 * cos_hr + cos_3 * sin_hr) - chord * sin_h
    cos_turn = 1.0 - 2.0 * sin_h * sin_h
    sin_turn = 2.0 * sin_h * cos_h
    heading = x[..., 2] + (w_true[..., 1] - u[..., 1]) * t
    out = np.empty(np.broadcast_shapes(px.shape, heading.shape) + (3,))
    out[..., 0] = cos_turn * px + sin_turn * py
    out[..., 1] = cos_turn * py - sin_turn * px
    out[..., 2] = wrap_angle(heading)
    return out


def _sin_over(sin_z: np.ndarray, z: np.ndarray) -> np.ndarray:
    """sin(z) / z from a precomputed sin(z), 1 at z == 0 (exact in floating point for z != 0)."""
    return np.divide(sin_z, z, out=np.ones_like(z), where=z != 0.0)


def error_derivative(x: np.ndarray, u: np.ndarray, w_true: np.ndarray) -> np.ndarray:
    """Right-hand side of the tracking-error ODE (used as the RK4 oracle and for linearisation).

    x1' = w x2 - v + v_r cos x3
    x2' = -w x1 + v_r sin x3
    x3' = w_r - w
    """
    v, w = u[..., 0], u[..., 1]
    v_r, w_r = w_true[..., 0], w_true[..., 1]
    return np.stack(
        [w * x[..., 1] - v + v_r * np.cos(x[..., 2]), -w * x[..., 0] + v_r * np.sin(x[..., 2]), w_r - w],
        axis=-1,
    )


@lru_cache(maxsize=16)
def gauss_legendre(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (cached, read-only)."""
    nodes, weights = np.polynomial.legendre.leggauss(order)
    nodes, weights = 0.5 * (nodes + 1.0), 0.5 * weights
    nodes.flags.writeable = False
    weights.flags.writeable = False
    return nodes, weights


@lru_cache(maxsize=16)
def _time_points(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes on [0, 1] followed by the end point 1, and the node weights (read-only)."""
    nodes, weights = gauss_legendre(order)
    points = np.append(nodes, 1.0)
    points.flags.writeable = False
    return points, weights


def interval_outcome(
    x: np.ndarray,
    u: np.ndarray,
    w_true: np.ndarray,
    tau: np.ndarray,
    cost: CostParams,
    order: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted running cost over one interval and the error at its end, on the exact flow.

    l(x, u, tau) = integral_0^tau g^s (x(s)' Q x(s) + u' R u) ds

    with g = gamma per second (``smdp``) or g = 1 (``per_transmission``, where discounting is
    per transmission and applied by the Bellman operator). Gauss-Legendre in time with
    ``order`` nodes (the flow is smooth within an interval, except for the kink of x3^2 where
    the wrapped heading crosses +-pi); the end point is evaluated in the same flow call.

    Parameters
    ----------
    x : (N, 3), u : (N, 2), w_true : (N, 2), tau : (N,); or, as in :func:`flow`, any batch
    shapes that broadcast against each other.

    Returns
    -------
    cost : (N,) running cost, the sampling cost S not included.
    x_end : (N, 3) error at time tau.
    """
    nodes_and_end, unit_weights = _time_points(order)
    tau = np.asarray(tau, dtype=np.float64)
    times = tau[..., None] * nodes_and_end
    states = flow(x[..., None, :], u[..., None, :], w_true[..., None, :], times)
    state_cost = (states[..., :-1, :] ** 2) @ np.asarray(cost.q)
    input_cost = (u**2) @ np.asarray(cost.r)
    rate = cost.log_gamma if cost.discounting == "smdp" else 0.0
    discount = np.exp(rate * times[..., :-1])
    running = tau * (((state_cost + input_cost[..., None]) * discount) @ unit_weights)
    return running, states[..., -1, :]


def advance_pose(pose: np.ndarray, velocity: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World pose of a unicycle after moving with constant (v, w) for time t, eq. (16) exactly.

    Parameters
    ----------
    pose : (N, 3) world poses (x [m], y [m], theta [rad]).
    velocity : (N, 2) constant (v [m/s], w [rad/s]).
    t : (N,) elapsed times [s].

    Returns
    -------
    (N, 3) poses; theta is wrapped to (-pi, pi].
    """
    d = arc_displacement(pose[:, 2], velocity, t)
    return np.column_stack([pose[:, 0] + d[:, 0], pose[:, 1] + d[:, 1], wrap_angle(pose[:, 2] + velocity[:, 1] * t)])
