"""Stabilising upper bounds tau_max(w_hat) on the transmission interval (docs/design.md 1.5).

Three providers share one interface (:class:`TauMaxProvider`): ``constant``, ``mati`` and
``lmi`` (the default). Each maps transmitted reference velocities w_hat = (v_r, w_r), shape
(N, 2), to bounds tau_max of shape (N,) in seconds, never below ``problem.tau_min``.

Linearised zero-order-hold loop
-------------------------------
The error ODE (``model.error_derivative``) with the held input u = control_law(x(t_i), w_hat)
and the true reference w_p = w_hat - e_w, linearised about x = 0, u = (v_hat, w_hat_r), is

    x' = A x + B u_lin,   u_lin = K x(t_i),
    A = [[0, w_hat_r, 0], [-w_hat_r, 0, v_p], [0, 0, 0]],  B = [[-1, 0], [0, 0], [0, -1]],
    K = [[k1, 0, 0], [0, k2 v_hat, k3]],

so A + BK = [[-k1, w_hat_r, 0], [-w_hat_r, 0, v_p], [0, -k2 v_hat, -k3]]. The angular rate
w_hat_r enters A through R1's own held rotation, the *true* linear reference speed v_p through
the x3 -> x2' coupling, and the controller's v_hat through K. The true angular reference
w_p,r does not enter the linear part at all: e_w only adds the constant offset
(v_p - v_hat, 0, w_p,r - w_hat_r) to x', a bounded input that shifts the equilibrium but does
not change the stability of the linear part. Over one interval of length tau the sampled loop
is x(t_i + tau) = Phi(tau) x(t_i) with Phi(tau) = e^{A tau} + (int_0^tau e^{A s} ds) B K.

Uncertainty set (what every bound is robust over)
-------------------------------------------------
Given w_hat, the parameters of the linear loop are p = (v_hat, w_hat_r, v_p). ``Domain``
documents that its box of transmitted velocities contains the true references with a margin
of the e_w half width, so the true speed v_p lies in [v_hat - a_v, v_hat + a_v] (the e_w box)
intersected with the true-reference box [v_lo + a_v, v_hi - a_v]. (Without that intersection
v_p <= 0 would be possible near v_hat = 0.2, where the linearisation is not stabilisable and no
tau_max exists.) Tables are built on a grid of w_hat nodes over the ``Domain`` box; the bound
stored at a node is robust over its *dual cell* (the node +- half a grid spacing in v_hat and
w_hat, clipped to the box) and over v_p in the set above: :func:`cell_parameter_samples`
returns 3 values per axis (ends and midpoint), 27 parameter points per node.

Runtime lookup: tau_max(w_hat) = the bound of the node whose dual cell contains w_hat (the
nearest node along each axis; on a cell boundary, where two dual cells meet, either node's
certificate covers w_hat and the lower-index one is used). That is as tight as the
certificates allow: the certificate of that node is robust over the whole cell, so it covers
w_hat for every tau up to its own value. (An earlier lookup took the minimum over the four
corners of the enclosing rectangle, which is also certified but gave, e.g., 0.669 s instead
of 0.834 s at w_hat = (1, 1).) Outside the grid (beyond a 1e-9 tolerance) the providers raise
:class:`InvalidInputError` naming the row: no certificate exists there, and clipping silently
would hand out an unproven bound.

Providers
---------
``constant``: a fixed value (validated: finite, > 0, >= tau_min).

``mati``: Carnevale-Teel-Nesic (2007) with one network node (lambda = 0). With the hold error
e = x(t_i) - x(t), the loop is x' = (A+BK) x + BK e, e' = -x' = -(A+BK) x - BK e, and e resets
to 0 at every transmission. With W(e) = |e|: |e'| <= ||BK|| W + |(A+BK) x|, so
L = ||BK||_2 = max(k1, sqrt((k2 v_hat)^2 + k3^2)) and H(x) = |(A+BK) x|. The gain gamma_e is the
L2 gain from e to H, i.e. the H-infinity norm of (A+BK, BK, A+BK, 0), computed by the
Hamiltonian bisection of Boyd-Balakrishnan-Kabamba (the upper end is returned, so gamma_e is an
over-estimate). Then T = arctan(r) / (L r), r = sqrt((gamma_e / L)^2 - 1) for gamma_e > L,
T = 1 / L for gamma_e = L and T = arctanh(r) / (L r), r = sqrt(1 - (gamma_e / L)^2) for
gamma_e < L (:func:`mati_bound`). Node value = min of T over the 27 parameter points. Honest
scope: gamma_e is a frozen-parameter gain (e_w constant along the trajectory); a per-interval
switching e_w is covered by the ``lmi`` certificate, not by this one. Tabulated at
construction (a few seconds for 12 x 12 nodes), looked up like the lmi table.

``lmi``: certified arbitrary-interval bound. For each node one P > 0 (normalised P >= I) with

    Phi_p(tau)' P Phi_p(tau) <= (1 - rate * tau) P

for all 27 parameter points p and every tau of a uniform grid (step ``tau_step``) on
[tau_min, tau_max (1 + margin)]; tau_max is the largest such value found by bisection
(cvxpy, ``scripts/generate_tau_max_table.py``). The solver is asked for that factor, but a P is
accepted (numpy check on every pair) with half the rate, 1 - rate tau / 2, the other half being
left to solver tolerance: the shipped P satisfy the half-rate factor (tests), not all of them
the full one. Hence V(x) = x'Px decreases by at least the factor (1 - rate tau_i / 2) at
every transmission for *any* sequence of intervals tau_i in [tau_min, tau_max] and any
per-interval e_w at the sampled points: exponential stability of the linearised sampled loop
under arbitrary switching. What is certified: the LMI at the sampled parameters and taus;
between samples the bound relies on the continuity of Phi plus the decay margin, which the
tests check on a denser tau grid and at random w_hat inside the dual cells (through the lookup,
at the point's own parameters). The nonlinear loop is covered only locally
(linearisation), the e_w offset only as a bounded disturbance (ISS of the linear part).
The table (axes, tau_max, P, settings) is ``models/tau_max_lmi.npz``; its sha256 and a summary
live in ``models/tau_max_lmi.json``; loading verifies the checksum and that the settings match
the ``ProblemConfig``. Runtime reads the table only (numpy).

Constant-interval limit
-----------------------
:func:`constant_interval_limit`: the largest T such that the spectral radius of Phi_p(T') is
< 1 for every constant T' <= T (scan), minimised over the parameter points. Every provider's
bound must lie below it (tests).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Protocol, runtime_checkable

import numpy as np
import scipy.linalg

from selftrig_ros.core.config import Domain, Gains, ProblemConfig
from selftrig_ros.core.errors import ConfigError, InvalidInputError, ModelFileError
from selftrig_ros.core.paths import default_models_dir
from selftrig_ros.core.validation import as_batch, finite_number

LMI_TABLE_FILE = "tau_max_lmi.npz"
LMI_CARD_FILE = "tau_max_lmi.json"
DEFAULT_GRID_SHAPE = (12, 12)
DEFAULT_CONSTANT_TAU_MAX = 0.3
SAMPLES_PER_AXIS = 3
GRID_TOLERANCE = 1e-9
NODE_LOOKUP = "dual_cell_node"
"""How a node table is read between nodes (in every card: a model trained on bounds read
another way refuses to load)."""
_INPUT_MATRIX = np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])


@runtime_checkable
class TauMaxProvider(Protocol):
    """Maps transmitted reference velocities to a stabilising bound on the interval."""

    @property
    def name(self) -> str:
        """The provider's name in a tau_max spec (mati, lmi, constant)."""

    def __call__(self, w_hat: np.ndarray) -> np.ndarray:
        """(N, 2) transmitted (v_r, w_r) -> (N,) tau_max [s], always >= problem.tau_min."""

    def describe(self) -> dict:
        """JSON-able description: name, parameters (and table file + sha256 for lmi)."""


# --------------------------------------------------------------------------------------------
# Linearised loop


def linearised_error_loop(
    w_ref: np.ndarray, gains: Gains, *, w_true: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, K of the error loop linearised about x = 0 under zero-order hold.

    Parameters
    ----------
    w_ref : (2,) or (N, 2) reference velocities (v_r [m/s], w_r [rad/s]) used by the controller
        (the transmitted w_hat).
    gains : gains of the tracking law.
    w_true : same shape as ``w_ref``, true reference velocities w_hat - e_w; defaults to
        ``w_ref`` (no reference error). Only its v_r enters A (see the module docstring).

    Returns
    -------
    A : (..., 3, 3), B : (..., 3, 2), K : (..., 2, 3), with ``...`` = () for a (2,) input and
        (N,) for (N, 2).
    """
    w_ref = np.asarray(w_ref, dtype=np.float64)
    w_true = w_ref if w_true is None else np.asarray(w_true, dtype=np.float64)
    if w_ref.shape[-1:] != (2,) or w_ref.ndim > 2 or w_true.shape != w_ref.shape:
        raise InvalidInputError(
            f"w_ref and w_true must both have shape (2,) or (N, 2), got {w_ref.shape} and {w_true.shape}"
        )
    batch = w_ref.shape[:-1]
    a_matrix = np.zeros(batch + (3, 3))
    a_matrix[..., 0, 1] = w_ref[..., 1]
    a_matrix[..., 1, 0] = -w_ref[..., 1]
    a_matrix[..., 1, 2] = w_true[..., 0]
    k_matrix = np.zeros(batch + (2, 3))
    k_matrix[..., 0, 0] = gains.k1
    k_matrix[..., 1, 1] = gains.k2 * w_ref[..., 0]
    k_matrix[..., 1, 2] = gains.k3
    b_matrix = np.broadcast_to(_INPUT_MATRIX, batch + (3, 2)).copy()
    return a_matrix, b_matrix, k_matrix


def zoh_transition(a_matrix: np.ndarray, b_matrix: np.ndarray, k_matrix: np.ndarray, tau) -> np.ndarray:
    """Sampled-loop transition Phi(tau) = e^{A tau} + (int_0^tau e^{A s} ds) B K.

    Uses expm of the augmented matrix [[A, B], [0, 0]] tau, whose top blocks are e^{A tau} and
    int_0^tau e^{A s} ds B.

    Parameters
    ----------
    a_matrix : (..., n, n), b_matrix : (..., n, m), k_matrix : (..., m, n).
    tau : scalar or array [s], broadcast against the leading dimensions of the matrices.

    Returns
    -------
    (broadcast(...), n, n) transition matrices.
    """
    a_matrix, b_matrix, k_matrix = (np.asarray(m, dtype=np.float64) for m in (a_matrix, b_matrix, k_matrix))
    tau = np.asarray(tau, dtype=np.float64)
    n, m = b_matrix.shape[-2:]
    batch = np.broadcast_shapes(a_matrix.shape[:-2], b_matrix.shape[:-2], k_matrix.shape[:-2], tau.shape)
    augmented = np.zeros(batch + (n + m, n + m))
    scale = tau[..., None, None]
    augmented[..., :n, :n] = a_matrix * scale
    augmented[..., :n, n:] = b_matrix * scale
    exponential = scipy.linalg.expm(augmented)
    return exponential[..., :n, :n] + exponential[..., :n, n:] @ np.broadcast_to(k_matrix, batch + (m, n))


def _loop_matrices(parameters: np.ndarray, gains: Gains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, K (leading dim S) of the parameter points p = (v_hat, w_hat_r, v_p), shape (S, 3)."""
    parameters = np.asarray(parameters, dtype=np.float64)
    w_true = np.column_stack([parameters[:, 2], parameters[:, 1]])
    return linearised_error_loop(parameters[:, :2], gains, w_true=w_true)


def transitions(parameters: np.ndarray, gains: Gains, taus: np.ndarray) -> np.ndarray:
    """Phi for every parameter point p = (v_hat, w_hat_r, v_p) and every tau.

    Parameters
    ----------
    parameters : (S, 3) points from :func:`cell_parameter_samples`.
    taus : (M,) intervals [s].

    Returns
    -------
    (S, M, 3, 3).
    """
    a_matrix, b_matrix, k_matrix = _loop_matrices(parameters, gains)
    taus = np.asarray(taus, dtype=np.float64)
    return zoh_transition(a_matrix[:, None], b_matrix[:, None], k_matrix[:, None], taus[None, :])


def uniform_transitions(parameters: np.ndarray, gains: Gains, start: float, step: float, count: int) -> np.ndarray:
    """Phi at tau_k = start + k step, k = 0..count-1, for every parameter point.

    Same values as :func:`transitions` on that grid, but exact powers of the augmented
    exponential, E(start + k step) = E(start) E(step)^k, replace one expm per tau.

    Returns
    -------
    (S, count, 3, 3).
    """
    a_matrix, b_matrix, k_matrix = _loop_matrices(parameters, gains)
    n, m = b_matrix.shape[-2:]
    augmented = np.zeros(a_matrix.shape[:-2] + (n + m, n + m))
    augmented[..., :n, :n] = a_matrix
    augmented[..., :n, n:] = b_matrix
    power = scipy.linalg.expm(augmented * start)
    increment = scipy.linalg.expm(augmented * step)
    blocks = np.empty((a_matrix.shape[0], count, n, n + m))
    for index in range(count):
        blocks[:, index] = power[:, :n, :]
        power = power @ increment
    return blocks[..., :n] + blocks[..., n:] @ k_matrix[:, None]


# --------------------------------------------------------------------------------------------
# Grid of reference velocities and the uncertainty set of a node


def reference_grid(domain: Domain, shape: tuple[int, ...] = DEFAULT_GRID_SHAPE) -> tuple[np.ndarray, np.ndarray]:
    """Uniform node axes (v_axis (n_v,), w_axis (n_w,)) over the Domain box of transmitted w_hat."""
    if len(shape) != 2 or min(shape) < 2:
        raise ConfigError(f"grid shape must be two sizes >= 2, got {shape!r}")
    return np.linspace(*domain.v_r_range, int(shape[0])), np.linspace(*domain.w_r_range, int(shape[1]))


def _true_speed_interval(v_hat: np.ndarray, problem: ProblemConfig) -> tuple[np.ndarray, np.ndarray]:
    """Interval of true speeds v_p: e_w box around v_hat, intersected with the true-reference box."""
    half_width = problem.noise.e_w_half_width[0]
    v_lo, v_hi = problem.domain.v_r_range
    if v_hi - v_lo <= 2.0 * half_width:
        raise ConfigError(
            f"Domain.v_r_range {problem.domain.v_r_range!r} must be wider than twice the e_w half width "
            f"{half_width!r}: it holds the true references with that margin"
        )
    return np.maximum(v_hat - half_width, v_lo + half_width), np.minimum(v_hat + half_width, v_hi - half_width)


def cell_parameter_samples(
    v_node: float, w_node: float, half_spacing: tuple[float, float], problem: ProblemConfig
) -> np.ndarray:
    """Parameter points (v_hat, w_hat_r, v_p) a node's bound is made robust over.

    v_hat and w_hat_r take 3 values on the node's dual cell (node +- ``half_spacing``, clipped to
    the Domain box); v_p takes 3 values on the true-speed interval of each v_hat.

    Returns
    -------
    (27, 3) array; where clipping makes points coincide, rows repeat (harmless, and every node
    gets the same number of rows so that grids batch).
    """
    domain = problem.domain
    offsets = np.linspace(-1.0, 1.0, SAMPLES_PER_AXIS)
    v_hats = np.clip(v_node + half_spacing[0] * offsets, *domain.v_r_range)
    w_hats = np.clip(w_node + half_spacing[1] * offsets, *domain.w_r_range)
    low, high = _true_speed_interval(v_hats, problem)
    v_trues = low[:, None] + (high - low)[:, None] * (0.5 * (offsets + 1.0))[None, :]
    v_grid, v_true_grid, w_grid = np.broadcast_arrays(
        v_hats[:, None, None], v_trues[:, :, None], w_hats[None, None, :])
    return np.stack([v_grid.ravel(), w_grid.ravel(), v_true_grid.ravel()], axis=1)


def grid_parameter_samples(v_axis: np.ndarray, w_axis: np.ndarray, problem: ProblemConfig) -> np.ndarray:
    """:func:`cell_parameter_samples` for every node: (n_v, n_w, 27, 3)."""
    half_spacing = (0.5 * float(v_axis[1] - v_axis[0]), 0.5 * float(w_axis[1] - w_axis[0]))
    return np.array([[cell_parameter_samples(v, w, half_spacing, problem) for w in w_axis] for v in v_axis])


def constant_interval_limit(
    parameters: np.ndarray, gains: Gains, tau_min: float, tau_step: float = 0.005, tau_stop: float = 5.0
) -> np.ndarray | float:
    """Largest scanned T with spectral radius of Phi_p(T') < 1 for all T' <= T and all points p.

    Parameters
    ----------
    parameters : (S, 3) parameter points, or (..., S, 3) for several sets at once.
    tau_min, tau_step, tau_stop : scan grid tau_min + k tau_step <= tau_stop [s]; the step is
        the resolution of the answer.

    Returns
    -------
    float for (S, 3), else (...) array: the last grid value before the first unstable one, the
    last grid value if none is unstable, 0.0 if tau_min itself is unstable.
    """
    parameters = np.asarray(parameters, dtype=np.float64)
    batch = parameters.shape[:-2]
    flat = parameters.reshape((-1,) + parameters.shape[-2:])
    count = int(math.floor((tau_stop - tau_min) / tau_step)) + 1
    first_unstable = np.full(flat.shape[0], count)
    chunk = 64
    for start in range(0, count, chunk):
        open_sets = np.flatnonzero(first_unstable == count)
        if open_sets.size == 0:
            break
        steps = min(chunk, count - start)
        points = flat[open_sets].reshape(-1, 3)
        phi = uniform_transitions(points, gains, tau_min + start * tau_step, tau_step, steps)
        radius = np.abs(np.linalg.eigvals(phi)).max(axis=-1).reshape(open_sets.size, -1, steps).max(axis=1)
        unstable = radius >= 1.0
        found = unstable.any(axis=1)
        first_unstable[open_sets[found]] = start + np.argmax(unstable[found], axis=1)
    last_stable = first_unstable - 1
    limits = np.where(last_stable >= 0, tau_min + last_stable * tau_step, 0.0).reshape(batch)
    return float(limits) if limits.ndim == 0 else limits


# --------------------------------------------------------------------------------------------
# Conservative node-table lookup (shared by mati and lmi)


@dataclass(frozen=True, kw_only=True, eq=False)
class _NodeTable:
    """tau_max at grid nodes; lookup = the bound of the node whose dual cell holds w_hat."""

    v_axis: np.ndarray
    w_axis: np.ndarray
    values: np.ndarray

    @functools.cached_property
    def _cell_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Inner dual-cell edges along each axis: the midpoints between neighbouring nodes."""
        return 0.5 * (self.v_axis[1:] + self.v_axis[:-1]), 0.5 * (self.w_axis[1:] + self.w_axis[:-1])

    @functools.cached_property
    def _accepted_box(self) -> tuple[np.ndarray, np.ndarray]:
        low = np.array([self.v_axis[0], self.w_axis[0]])
        high = np.array([self.v_axis[-1], self.w_axis[-1]])
        return low - GRID_TOLERANCE, high + GRID_TOLERANCE

    def lookup(self, w_hat) -> np.ndarray:
        w_hat = as_batch(w_hat, 2, "w_hat")
        low, high = self._accepted_box
        outside = ((w_hat < low) | (w_hat > high)).any(axis=1)
        if outside.any():
            row = int(np.flatnonzero(outside)[0])
            raise InvalidInputError(
                f"w_hat row {row} = {w_hat[row].tolist()} lies outside the tau_max grid "
                f"v_r in [{self.v_axis[0]}, {self.v_axis[-1]}], w_r in [{self.w_axis[0]}, {self.w_axis[-1]}]: "
                "no certified bound there"
            )
        v_edges, w_edges = self._cell_edges
        # side="left": a point on an edge belongs to the lower node, whose cell is closed there.
        return self.values[np.searchsorted(v_edges, w_hat[:, 0]), np.searchsorted(w_edges, w_hat[:, 1])]


# --------------------------------------------------------------------------------------------
# MATI (Carnevale-Teel-Nesic)


def mati_bound(gamma_e, lipschitz) -> np.ndarray:
    """Carnevale-Teel-Nesic MATI with lambda = 0 (all three branches, continuous in gamma_e / L).

    Parameters
    ----------
    gamma_e : array, L2 gain from the hold error to H (> 0).
    lipschitz : array, growth bound L of the hold error (> 0), broadcast against ``gamma_e``.

    Returns
    -------
    Array of T [s].
    """
    gamma_e, lipschitz = np.broadcast_arrays(np.asarray(gamma_e, float), np.asarray(lipschitz, float))
    if not (np.all(gamma_e > 0) and np.all(lipschitz > 0)):
        raise InvalidInputError("mati_bound needs gamma_e > 0 and L > 0")
    ratio = gamma_e / lipschitz
    with np.errstate(invalid="ignore", divide="ignore"):
        r_above = np.sqrt(np.maximum(ratio**2 - 1.0, 0.0))
        r_below = np.sqrt(np.maximum(1.0 - ratio**2, 0.0))
        above = np.arctan(r_above) / (lipschitz * r_above)
        below = np.arctanh(r_below) / (lipschitz * r_below)
    return np.where(ratio > 1.0, above, np.where(ratio < 1.0, below, 1.0 / lipschitz))


def hinf_norm(a_matrix: np.ndarray, b_matrix: np.ndarray, c_matrix: np.ndarray, rel_tol: float = 1e-5) -> np.ndarray:
    """Upper bound on ||C (sI - A)^{-1} B||_inf for Hurwitz A (batched Hamiltonian bisection).

    gamma exceeds the norm iff the Hamiltonian [[A, B B'/gamma], [-C'C/gamma, -A']] has no
    eigenvalue on the imaginary axis. The lower end starts at the largest singular value over
    a logarithmic frequency sweep; the returned upper end is within ``rel_tol`` of it.

    Parameters
    ----------
    a_matrix : (S, n, n), b_matrix : (S, n, m), c_matrix : (S, p, n).

    Returns
    -------
    (S,) array.
    """
    if np.linalg.eigvals(a_matrix).real.max() >= 0.0:
        raise InvalidInputError("hinf_norm needs Hurwitz A matrices")
    n = a_matrix.shape[-1]
    frequencies = np.concatenate([[0.0], np.logspace(-2, 2, 30)])
    resolvent = np.linalg.solve(1j * frequencies[None, :, None, None] * np.eye(n) - a_matrix[:, None], b_matrix[:, None])
    lower = np.linalg.svd(c_matrix[:, None] @ resolvent, compute_uv=False).max(axis=(1, 2))
    upper = 2.0 * lower + 1e-12
    bb = b_matrix @ np.swapaxes(b_matrix, -1, -2)
    cc = np.swapaxes(c_matrix, -1, -2) @ c_matrix
    a_t = np.swapaxes(a_matrix, -1, -2)

    def crosses_axis(gamma: np.ndarray) -> np.ndarray:
        g = gamma[:, None, None]
        hamiltonian = np.block([[a_matrix, bb / g], [-cc / g, -a_t]])
        eigenvalues = np.linalg.eigvals(hamiltonian)
        scale = 1.0 + np.abs(eigenvalues).max(axis=1, keepdims=True)
        return (np.abs(eigenvalues.real) < 1e-8 * scale).any(axis=1)

    while crosses_axis(upper).any():
        upper = np.where(crosses_axis(upper), 2.0 * upper, upper)
    while ((upper - lower) > rel_tol * upper).any():
        middle = 0.5 * (lower + upper)
        crossing = crosses_axis(middle)
        lower = np.where(crossing, middle, lower)
        upper = np.where(crossing, upper, middle)
    return upper


def mati_constants(parameters: np.ndarray, gains: Gains) -> tuple[np.ndarray, np.ndarray]:
    """L = ||BK||_2 and gamma_e = ||(A+BK)(sI - A - BK)^{-1} BK||_inf per parameter point.

    Parameters
    ----------
    parameters : (S, 3) points (v_hat, w_hat_r, v_p).

    Returns
    -------
    (L (S,), gamma_e (S,)).
    """
    a_matrix, b_matrix, k_matrix = _loop_matrices(parameters, gains)
    feedback = b_matrix @ k_matrix
    closed_loop = a_matrix + feedback
    lipschitz = np.linalg.norm(feedback, ord=2, axis=(1, 2))
    return lipschitz, hinf_norm(closed_loop, feedback, closed_loop)


# --------------------------------------------------------------------------------------------
# Providers


@dataclass(frozen=True, kw_only=True)
class ConstantTauMax:
    """tau_max = ``value`` [s] for every w_hat.

    No certificate. The default 0.3 s lies below the constant-interval limit of every node of
    the default problem (minimum 0.36 s, tests) but carries no arbitrary-switching guarantee.
    """

    problem: ProblemConfig
    value: float = DEFAULT_CONSTANT_TAU_MAX
    name: str = field(default="constant", init=False)

    def __post_init__(self) -> None:
        value = finite_number("constant tau_max value", self.value, above=0)
        if value < self.problem.tau_min:
            raise ConfigError(f"constant tau_max value = {self.value!r} is below tau_min = {self.problem.tau_min!r}")
        object.__setattr__(self, "value", value)

    def __call__(self, w_hat: np.ndarray) -> np.ndarray:
        return np.full(as_batch(w_hat, 2, "w_hat").shape[0], self.value)

    def describe(self) -> dict:
        return {"name": self.name, "parameters": {"value": self.value, "tau_min": self.problem.tau_min}}


@dataclass(frozen=True, kw_only=True, eq=False)
class _TabulatedTauMax:
    """Base of the table providers (mati, lmi): holds their :class:`_NodeTable` and reads it."""

    _table: _NodeTable = field(init=False, repr=False)

    def _set_table(self, v_axis: np.ndarray, w_axis: np.ndarray, values: np.ndarray) -> None:
        """Install the node table (from ``__post_init__``; the dataclass is frozen)."""
        object.__setattr__(self, "_table", _NodeTable(v_axis=v_axis, w_axis=w_axis, values=values))

    @property
    def node_values(self) -> np.ndarray:
        """(n_v, n_w) read-only node bounds [s]."""
        return self._table.values

    def __call__(self, w_hat: np.ndarray) -> np.ndarray:
        return self._table.lookup(w_hat)


@dataclass(frozen=True, kw_only=True, eq=False)
class MatiTauMax(_TabulatedTauMax):
    """Carnevale-Teel-Nesic MATI of the linearised loop, tabulated on a w_hat grid at construction."""

    problem: ProblemConfig
    grid_shape: tuple[int, int] = DEFAULT_GRID_SHAPE
    name: str = field(default="mati", init=False)

    def __post_init__(self) -> None:
        shape = tuple(int(n) for n in self.grid_shape)
        object.__setattr__(self, "grid_shape", shape)
        v_axis, w_axis = reference_grid(self.problem.domain, shape)
        samples = grid_parameter_samples(v_axis, w_axis, self.problem)
        lipschitz, gamma_e = mati_constants(samples.reshape(-1, 3), self.problem.gains)
        node_min = mati_bound(gamma_e, lipschitz).reshape(samples.shape[:3]).min(axis=2)
        values = np.maximum(node_min, self.problem.tau_min)
        values.setflags(write=False)
        self._set_table(v_axis, w_axis, values)

    def describe(self) -> dict:
        return {
            "name": self.name,
            "parameters": {"grid_shape": list(self.grid_shape), "tau_min": self.problem.tau_min,
                           "e_w_half_width": list(self.problem.noise.e_w_half_width)},
            "lookup": NODE_LOOKUP,
        }


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def table_settings(problem: ProblemConfig) -> dict[str, np.ndarray]:
    """The table fields that must match the problem the table is used for."""
    return {
        "gains": np.array([problem.gains.k1, problem.gains.k2, problem.gains.k3]),
        "e_w_half_width": np.array(problem.noise.e_w_half_width),
        "v_r_range": np.array(problem.domain.v_r_range),
        "w_r_range": np.array(problem.domain.w_r_range),
    }


@dataclass(frozen=True, kw_only=True, eq=False)
class LmiTauMax(_TabulatedTauMax):
    """Certified arbitrary-interval bound read from ``models/tau_max_lmi.npz`` (checksum-verified)."""

    problem: ProblemConfig
    models_dir: Path | None = None
    name: str = field(default="lmi", init=False)
    table_path: Path = field(init=False)
    sha256: str = field(init=False)
    certificates: np.ndarray = field(init=False, repr=False)
    settings: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        directory = Path(self.models_dir) if self.models_dir is not None else default_models_dir()
        table_path, card_path = directory / LMI_TABLE_FILE, directory / LMI_CARD_FILE
        for path in (table_path, card_path):
            if not path.is_file():
                raise ModelFileError(
                    f"tau_max table file {path} is missing; regenerate with scripts/generate_tau_max_table.py"
                )
        try:
            expected = json.loads(card_path.read_text())["sha256"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ModelFileError(f"{card_path} is unreadable or has no 'sha256' entry: {exc}") from exc
        actual = file_sha256(table_path)
        if actual != expected:
            raise ModelFileError(
                f"checksum mismatch for {table_path}: sha256 {actual}, {card_path.name} expects {expected}; "
                "the table was modified or belongs to another card"
            )
        try:
            with np.load(table_path, allow_pickle=False) as archive:
                data = {key: archive[key] for key in archive.files}
        except (OSError, ValueError) as exc:
            raise ModelFileError(f"cannot read {table_path}: {exc}") from exc
        required = {"v_axis", "w_axis", "tau_max", "P", "tau_min", *table_settings(self.problem)}
        missing = sorted(required - set(data))
        if missing:
            raise ModelFileError(f"{table_path} lacks the arrays {', '.join(missing)}")
        for key, wanted in table_settings(self.problem).items():
            if data[key].shape != wanted.shape or not np.allclose(data[key], wanted, rtol=0, atol=1e-12):
                raise ModelFileError(
                    f"{table_path} was built for {key}={data[key].tolist()}, the problem has {wanted.tolist()}; "
                    "regenerate the table for this configuration"
                )
        tau_max = data["tau_max"]
        if float(data["tau_min"]) > self.problem.tau_min or tau_max.min() < self.problem.tau_min:
            raise ModelFileError(
                f"{table_path} certifies [{float(data['tau_min'])}, tau_max >= {tau_max.min()}] which does not "
                f"cover tau_min = {self.problem.tau_min}"
            )
        for array in data.values():
            array.setflags(write=False)
        object.__setattr__(self, "table_path", table_path)
        object.__setattr__(self, "sha256", actual)
        object.__setattr__(self, "certificates", data["P"])
        object.__setattr__(self, "settings", data)
        self._set_table(data["v_axis"], data["w_axis"], tau_max)

    def describe(self) -> dict:
        scalar_settings = {key: value.item() for key, value in self.settings.items() if value.ndim == 0}
        return {
            "name": self.name,
            "parameters": {"grid_shape": list(self._table.values.shape), **scalar_settings},
            # The name, not the path: a model trained in the checkout must load from an install.
            "table_file": self.table_path.name,
            "sha256": self.sha256,
            "lookup": NODE_LOOKUP,
        }


_PROVIDERS = {"constant": (ConstantTauMax, {"value"}), "mati": (MatiTauMax, {"grid_shape"}), "lmi": (LmiTauMax, set())}


def make_tau_max(spec: str | Mapping, problem: ProblemConfig, models_dir: Path | None = None) -> TauMaxProvider:
    """Build a provider from ``"lmi" | "mati" | "constant"`` or a mapping such as
    ``{"name": "constant", "value": 0.5}`` or ``{"name": "mati", "grid_shape": [12, 12]}``.

    Raises
    ------
    ConfigError
        Unknown provider names or keys (named in the message), invalid values.
    ModelFileError
        For ``lmi`` when the table is missing, corrupt or built for another configuration.
    """
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, Mapping):
        raise ConfigError(f"tau_max spec must be a name or a mapping, got {spec!r}")
    options = dict(spec)
    name = options.pop("name", None)
    if name not in _PROVIDERS:
        raise ConfigError(f"unknown tau_max provider {name!r} (known: {', '.join(_PROVIDERS)})")
    provider_class, known = _PROVIDERS[name]
    unknown = sorted(set(options) - known, key=str)
    if unknown:
        raise ConfigError(f"unknown keys for tau_max provider {name!r}: {', '.join(map(str, unknown))} "
                          f"(known: {', '.join(sorted(known)) or 'none'})")
    if name == "lmi":
        return LmiTauMax(problem=problem, models_dir=models_dir)
    return provider_class(problem=problem, **options)
