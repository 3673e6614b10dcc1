"""The SMDP Bellman operator of optimal self-triggering (docs/design.md 1.1, 1.4; paper eqs. 9-10).

    (M V)(x, w_hat) = min_{tau in [tau_min, tau_max(w_hat)]} Q(x, w_hat, tau)

    Q(x, w_hat, tau) = E_{e_w} [ integral_0^tau gamma^s (x'Qx + u'Ru) ds + S + gamma^tau V(x(tau), w_hat) ]

with u = control_law(x, w_hat) held over the interval, the true reference w_hat - e_w, and
x(tau) the exact flow. ``discounting="per_transmission"`` gives the paper's literal eq. (9):
undiscounted integral, + S, + gamma V (one factor per transmission).

The expectation over e_w is a tensor Simpson rule on the e_w box; the minimisation is a grid
over [tau_min, tau_max] refined by batched golden-section searches around the best few grid
points. Everything is batched over states and chunked to bound memory.

Successor values are projected onto V >= V_lb(w_hat), the cost of transmitting as rarely as
allowed with no tracking cost: every policy transmits at least once per tau_max, so
V*(x) >= S / (1 - gamma^tau_max) (SMDP) or S / (1 - gamma) (per transmission). Projecting onto
a set that contains V* is non-expansive, so the fixed point is unchanged, but an approximator
can no longer drift below it where gamma^tau* ~ 1 (large errors, tau* ~ tau_min) makes the
backup only weakly contractive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.dynamics.model import control_law, interval_outcome, wrap_angle
from selftrig_ros.core.dp.quadrature import golden_section_minimize, tensor_expectation_rule
from selftrig_ros.core.validation import as_batch

ValueFunction = Callable[[np.ndarray], np.ndarray]
"""Maps features (N, 5) = (x1, x2, x3, v_r, w_r) to values (N,)."""


@dataclass(frozen=True, kw_only=True)
class BellmanSettings:
    """Numerical settings of the operator.

    simpson_points : Simpson points per e_w axis (odd; 3 gives the paper's 3x3 rule).
    tau_grid : grid points on [tau_min, tau_max] (>= 3).
    refine_starts : how many of the best grid points start a golden-section refinement.
    golden_iterations : bracket reductions per refinement (each x0.618).
    time_order : Gauss-Legendre nodes of the running-cost integral.
    chunk_rows : bound on states x taus x e_w nodes evaluated at once (memory).
    """

    simpson_points: int = 3
    tau_grid: int = 12
    refine_starts: int = 2
    golden_iterations: int = 16
    time_order: int = 8
    chunk_rows: int = 400_000

    def __post_init__(self) -> None:
        if self.tau_grid < 3:
            raise ConfigError(f"tau_grid must be >= 3, got {self.tau_grid!r}")
        if not (1 <= self.refine_starts <= self.tau_grid):
            raise ConfigError(f"refine_starts must lie in [1, tau_grid], got {self.refine_starts!r}")
        if self.golden_iterations < 0 or self.time_order < 1 or self.chunk_rows < 1:
            raise ConfigError(f"invalid Bellman settings: {self!r}")
        tensor_expectation_rule((1.0, 1.0), self.simpson_points)  # validates the point count


@dataclass(frozen=True)
class BellmanResult:
    """Result of one batched backup.

    value : (N,) (M V)(x).
    tau_star : (N,) minimising interval [s].
    tau_max : (N,) upper bound used [s].
    tau_grid, q_grid : (N, K) the coarse grid and Q on it (diagnostics: the Q(tau) curve).
    clipped_states : input states clipped to C_x.
    clipped_successors : successor states clipped to C_x before evaluating V.
    """

    value: np.ndarray
    tau_star: np.ndarray
    tau_max: np.ndarray
    tau_grid: np.ndarray
    q_grid: np.ndarray
    clipped_states: int
    clipped_successors: int


def clip_states(x: np.ndarray, x_half_width: float) -> tuple[np.ndarray, int]:
    """Clip x1, x2 to C_x and wrap x3; returns the states and how many rows were clipped."""
    clipped = x.copy()
    clipped[:, 2] = wrap_angle(x[:, 2])
    return clipped, _clip_positions(clipped, x_half_width)


def _clip_positions(x: np.ndarray, x_half_width: float) -> int:
    """Clip x1, x2 of (N, 3) states to C_x in place; returns how many rows were outside."""
    positions = x[:, :2]
    outside = int(np.count_nonzero((np.abs(positions) > x_half_width).any(axis=1)))
    if outside:
        np.minimum(np.maximum(positions, -x_half_width, out=positions), x_half_width, out=positions)
    return outside


class FlooredValue:
    """A value function written as V(f) = V_lb(w_hat) + excess(f) (Callable like ValueFunction).

    V_lb is :meth:`BellmanOperator.value_lower_bound` of the problem and tau_max provider
    given here. An operator for the same problem and the same provider object knows V_lb of
    every successor already, so it evaluates only ``excess`` there: V_lb + max(excess, 0) is
    exactly the projection max(V, V_lb) it applies to any value function, without a tau_max
    lookup per successor row.
    """

    def __init__(self, excess: ValueFunction, *, problem: ProblemConfig, tau_max) -> None:
        self.excess = excess
        self.problem = problem
        self.tau_max = tau_max
        self._operator = BellmanOperator(problem=problem, tau_max=tau_max)

    def __call__(self, features: np.ndarray) -> np.ndarray:
        features = as_batch(features, 5, "features")
        return self._operator.value_lower_bound(features[:, 3:]) + self.excess(features)

    def lower_bound(self, w_hat: np.ndarray) -> np.ndarray:
        return self._operator.value_lower_bound(w_hat)


def inside_region(states: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Whether each state (N, >= 3) lies in its region, (N, 2) or one (2,) for all: |x1|, |x2| <= a
    [m] and |x3| <= h [rad] for a region (a, h), x3 wrapped to (-pi, pi]."""
    regions = np.broadcast_to(regions, (states.shape[0], 2))
    heading = np.abs(wrap_angle(states[:, 2]))
    return (np.abs(states[:, :2]) <= regions[:, :1]).all(axis=1) & (heading <= regions[:, 1])


class RegionalValue:
    """Two value functions, each serving the decisions made in its region of the state.

    A decision at a state x inside the region (|x1|, |x2| <= ``half_widths[0]`` [m], |x3| <=
    ``half_widths[1]`` [rad]) evaluates every successor on ``near``, one outside it on ``far``:
    :meth:`BellmanOperator.q_values` splits its rows by the decision state. A blend of two fits
    in a band would mix their slopes within one Q curve, and the greedy rule then picks tau_min
    wherever the mixture's error grows by more than S over one interval (README, "Far from the
    loop"). Called on feature rows, it is the piece each row's own state lies in.
    """

    def __init__(self, near: ValueFunction, far: ValueFunction, half_widths) -> None:
        self.near = near
        self.far = far
        self.half_widths = np.asarray(half_widths, dtype=np.float64).reshape(2)

    def inside(self, x: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each state (N, >= 3) lies in the near region."""
        return inside_region(x, self.half_widths)

    def __call__(self, features: np.ndarray) -> np.ndarray:
        features = as_batch(features, 5, "features")
        inside = self.inside(features)
        out = np.empty(features.shape[0])
        for piece, rows in ((self.near, inside), (self.far, ~inside)):
            if rows.any():
                out[rows] = piece(features[rows])
        return out


class BellmanOperator:
    """Batched Bellman backups for one problem and tau_max provider."""

    def __init__(self, *, problem: ProblemConfig, tau_max, settings: BellmanSettings | None = None) -> None:
        self.problem = problem
        self.tau_max = tau_max
        self.settings = settings or BellmanSettings()
        self._e_w, self._e_w_weights = tensor_expectation_rule(problem.noise.e_w_half_width, self.settings.simpson_points)

    @property
    def quadrature_nodes(self) -> int:
        return int(self._e_w_weights.size)

    @property
    def expectation_rule(self) -> tuple[np.ndarray, np.ndarray]:
        """(e_w nodes (M, 2), weights (M,)): the rule Q averages over, in the order value_fn sees them."""
        return self._e_w.copy(), self._e_w_weights.copy()

    def discount(self, tau: np.ndarray) -> np.ndarray:
        """Factor on V after an interval tau [s], same shape: gamma^tau (smdp) or gamma (per transmission)."""
        cost = self.problem.cost
        tau = np.asarray(tau, dtype=np.float64)
        if cost.discounting == "smdp":
            return np.exp(cost.log_gamma * tau)
        return np.full_like(tau, cost.gamma)

    def bounds(self, w_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau_min, tau_max) per state; tau_max is floored at tau_min."""
        upper = np.maximum(np.asarray(self.tau_max(w_hat), dtype=np.float64), self.problem.tau_min)
        return np.full_like(upper, self.problem.tau_min), upper

    def value_lower_bound(self, w_hat: np.ndarray, tau_max: np.ndarray | None = None) -> np.ndarray:
        """V_lb(w_hat) (N,): a lower bound of V* at any state with this reference.

        ``tau_max`` (N,), when the caller already has it, saves the provider lookup.
        """
        cost = self.problem.cost
        if cost.discounting == "smdp":
            upper = self.bounds(w_hat)[1] if tau_max is None else tau_max
            per_interval = np.exp(cost.log_gamma * upper)
        else:
            per_interval = np.full(w_hat.shape[0], cost.gamma)
        return cost.sampling_cost / (1.0 - per_interval)

    def q_values(self, x: np.ndarray, w_hat: np.ndarray, tau: np.ndarray, value_fn: ValueFunction,
                 value_floor: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """Q(x, w_hat, tau) for states (N, 3), references (N, 2) and intervals (N, K).

        ``value_floor`` (N,) is :meth:`value_lower_bound` when the caller has computed it.
        Returns the (N, K) values and the number of successor states clipped to C_x. A
        :class:`RegionalValue` answers each state's row with the piece of its region.
        """
        if value_floor is None:
            value_floor = self.value_lower_bound(w_hat)
        if isinstance(value_fn, RegionalValue):
            q = np.empty(tau.shape)
            clipped = 0
            inside = value_fn.inside(x)
            for piece, rows in ((value_fn.near, inside), (value_fn.far, ~inside)):
                if rows.any():
                    q[rows], c = self.q_values(x[rows], w_hat[rows], tau[rows], piece, value_floor[rows])
                    clipped += c
            return q, clipped
        n, k = tau.shape
        m = self._e_w_weights.size
        rows_per_state = k * m
        chunk = max(1, self.settings.chunk_rows // rows_per_state)
        q = np.empty((n, k))
        clipped = 0
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            q[start:stop], c = self._q_chunk(x[start:stop], w_hat[start:stop], tau[start:stop], value_fn,
                                             value_floor[start:stop])
            clipped += c
        return q, clipped

    def _outcomes(self, x, w_hat, tau) -> tuple[np.ndarray, np.ndarray, int]:
        """Running costs (n, k, M), clipped successor feature rows (n * k * M, 5) in (state,
        interval, e_w node) order, and how many were clipped, for states (n, 3), references
        (n, 2) and intervals (n, k)."""
        n, k = tau.shape
        m = self._e_w_weights.size
        u = control_law(x, w_hat, self.problem.gains)
        # Axes (state, interval, e_w node): per-state and per-interval work is not repeated.
        w_true = w_hat[:, None, None, :] - self._e_w[None, None, :, :]
        running, x_end = interval_outcome(x[:, None, None, :], u[:, None, None, :], w_true, tau[:, :, None],
                                          self.problem.cost, self.settings.time_order)
        successors = np.empty((n, k * m, 5))
        successors[:, :, :3] = x_end.reshape(n, k * m, 3)
        successors[:, :, 3:] = w_hat[:, None, :]
        successors = successors.reshape(n * k * m, 5)
        clipped = _clip_positions(successors[:, :3], self.problem.domain.x_half_width)
        return running, successors, clipped

    def _q_chunk(self, x, w_hat, tau, value_fn, value_floor) -> tuple[np.ndarray, int]:
        n, k = tau.shape
        m = self._e_w_weights.size
        running, successors, clipped = self._outcomes(x, w_hat, tau)
        floor = np.repeat(value_floor, k * m)
        if self.knows_floor_of(value_fn):
            v_next = floor + np.maximum(value_fn.excess(successors), 0.0)
        else:
            v_next = np.maximum(value_fn(successors), floor)
        outcome = running + self.problem.cost.sampling_cost + self.discount(tau)[:, :, None] * v_next.reshape(n, k, m)
        return outcome @ self._e_w_weights, clipped

    def policy_evaluation_terms(self, x: np.ndarray, w_hat: np.ndarray, tau: np.ndarray,
                                basis: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the evaluation equation of the policy that waits ``tau`` needs on a linear basis.

        V(x) = c(x) + d(x) E[V(x')] is the value of that policy; with V = basis' theta it reads
        basis(x)' theta = c(x) + d(x) psi(x)' theta, which LSTD solves for theta.

        Parameters
        ----------
        x : (N, 3) states; w_hat : (N, 2) transmitted references; tau : (N,) intervals [s].
        basis : feature rows (R, 5) -> (R, F), e.g. PolynomialApproximator.basis.

        Returns
        -------
        c : (N,) expected discounted running cost of the interval plus S (cost units).
        d : (N,) the discount on the successor's value (:meth:`discount`).
        psi : (N, F) expected basis at the successor, over the e_w rule (positions clipped to C_x).
        """
        x = as_batch(x, 3, "states")
        w_hat = as_batch(w_hat, 2, "reference velocities")
        tau = np.asarray(tau, dtype=np.float64).reshape(-1, 1)
        if not x.shape[0] == w_hat.shape[0] == tau.shape[0]:
            raise ConfigError(f"states, references and intervals differ in length: {x.shape[0]}, {w_hat.shape[0]}, "
                              f"{tau.shape[0]}")
        m = self._e_w_weights.size
        chunk = max(1, self.settings.chunk_rows // m)
        cost = np.empty(x.shape[0])
        successor_basis: list[np.ndarray] = []
        for start in range(0, x.shape[0], chunk):
            rows = slice(start, start + chunk)
            running, successors, _clipped = self._outcomes(x[rows], w_hat[rows], tau[rows])
            cost[rows] = running[:, 0] @ self._e_w_weights + self.problem.cost.sampling_cost
            features = basis(successors)
            successor_basis.append(np.einsum("nmf,m->nf", features.reshape(-1, m, features.shape[1]), self._e_w_weights))
        return cost, self.discount(tau[:, 0]), np.concatenate(successor_basis)

    def knows_floor_of(self, value_fn) -> bool:
        """Whether ``value_fn`` is a FlooredValue of this problem and tau_max provider, so that
        V_lb + max(excess, 0) is the projection this operator applies (no V_lb lookup per row)."""
        return isinstance(value_fn, FlooredValue) and value_fn.tau_max is self.tau_max and value_fn.problem == self.problem

    def __call__(self, x, w_hat, value_fn: ValueFunction) -> BellmanResult:
        """Apply M to ``value_fn`` at states x (N, 3) with transmitted references w_hat (N, 2)."""
        x = as_batch(x, 3, "states")
        w_hat = as_batch(w_hat, 2, "reference velocities")
        if x.shape[0] != w_hat.shape[0]:
            raise ConfigError(f"states and references differ in length: {x.shape[0]} vs {w_hat.shape[0]}")
        x, clipped_states = clip_states(x, self.problem.domain.x_half_width)
        settings = self.settings
        lower, upper = self.bounds(w_hat)
        fractions = np.linspace(0.0, 1.0, settings.tau_grid)
        tau_grid = lower[:, None] + (upper - lower)[:, None] * fractions[None, :]
        floor = self.value_lower_bound(w_hat, upper)
        q_grid, clipped_successors = self.q_values(x, w_hat, tau_grid, value_fn, floor)

        best_grid = np.argmin(q_grid, axis=1)
        tau_star = np.take_along_axis(tau_grid, best_grid[:, None], 1)[:, 0]
        value = np.take_along_axis(q_grid, best_grid[:, None], 1)[:, 0]
        if settings.golden_iterations > 0:
            starts = np.argsort(q_grid, axis=1, kind="stable")[:, : settings.refine_starts]
            bracket_lo = np.take_along_axis(tau_grid, np.maximum(starts - 1, 0), 1)
            bracket_hi = np.take_along_axis(tau_grid, np.minimum(starts + 1, settings.tau_grid - 1), 1)
            counter = [0]

            def objective(taus: np.ndarray) -> np.ndarray:
                q, c = self.q_values(x, w_hat, taus, value_fn, floor)
                counter[0] += c
                return q

            refined_tau, refined_q = golden_section_minimize(objective, bracket_lo, bracket_hi, settings.golden_iterations)
            best_refined = np.argmin(refined_q, axis=1)[:, None]
            refined_tau = np.take_along_axis(refined_tau, best_refined, 1)[:, 0]
            refined_q = np.take_along_axis(refined_q, best_refined, 1)[:, 0]
            better = refined_q < value
            tau_star = np.where(better, refined_tau, tau_star)
            value = np.where(better, refined_q, value)
            clipped_successors += counter[0]
        return BellmanResult(
            value=value,
            tau_star=tau_star,
            tau_max=upper,
            tau_grid=tau_grid,
            q_grid=q_grid,
            clipped_states=clipped_states,
            clipped_successors=clipped_successors,
        )
