"""Reference optimum for one constant reference segment: value iteration on a fine 3-D grid.

With the transmitted reference w_hat fixed (one segment of the case study), the value is a
function of the error x = (x1, x2, x3) alone. We represent it by its values on a regular grid
(x1, x2 on [-b, b], x3 periodic on (-pi, pi]) and multilinear interpolation between nodes, and
apply the exact Bellman operator of :mod:`selftrig_ros.core.dp.bellman` (same e_w quadrature, same
flow, same tau bounds) at every node until sup |M V - V| < tol. The fixed point is the optimal
value of the grid-discretised problem; its greedy policy is the reference the network's ADP
policy is measured against.

Solver
------
Multilinear interpolation is linear in the node values with non-negative weights summing to 1,
so for a policy tau(x) fixed per node the backup is affine: V = c + P V with row sums of P
equal to the discount gamma^tau. ``method="value_iteration"`` applies M synchronously to all
nodes; each backup contracts by at most gamma^tau_min, and with gamma = 0.96 per second and tau
~ 0.7 s the error shrinks by ~3 % per backup, i.e. ~500 backups to reach 1e-3 from V ~ 500.
``method="policy_iteration"`` (the default) therefore alternates a backup (policy improvement,
which also yields the stopping test sup |M V - V|) with exact policy evaluation of its greedy
tau (a sparse linear solve): the same fixed point and the same stopping rule, in a handful of
backups (Howard; Puterman, ch. 6.4).

Clipping: successors outside the box are clipped to it before interpolation (the operator
first clips to C_x). Their count is reported; choose the box so that they do not matter for
the reported states (:func:`box_sensitivity`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings, ValueFunction
from selftrig_ros.core.dp.grid import GridSpec, GridValueFunction, multilinear_stencil
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, InvalidInputError
from selftrig_ros.core.dynamics.model import wrap_angle
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.evaluation.simulation import CASE_STUDY_INITIAL_ERROR
from selftrig_ros.core.validation import as_batch

REFERENCE_SETTINGS = BellmanSettings(tau_grid=12, refine_starts=1, golden_iterations=14)
"""Operator settings of the reference: 12 grid taus plus a golden refinement to ~1e-4 of the
grid spacing (Q is flat at its minimum, so the value error is second order in the tau error)."""

METHODS = ("policy_iteration", "value_iteration")


class _SuccessorRecorder:
    """A constant value_fn that keeps the successor states it is asked about, in order."""

    def __init__(self, constant: float) -> None:
        self.constant = constant
        self.states: list[np.ndarray] = []

    def __call__(self, features: np.ndarray) -> np.ndarray:
        self.states.append(features[:, :3].copy())
        return np.full(features.shape[0], self.constant)


def policy_model(operator: BellmanOperator, spec: GridSpec, w_hat: np.ndarray, tau: np.ndarray
                 ) -> tuple[np.ndarray, scipy.sparse.csr_matrix, int]:
    """Affine backup of a fixed policy on the grid: (T_tau V)[n] = cost[n] + (P V)[n].

    Parameters
    ----------
    w_hat : (2,) the segment's reference; tau : (size,) interval per node [s].

    Returns
    -------
    cost : (size,) expected running + sampling cost of the first interval; P : (size, size)
    sparse, row n = discount(tau_n) x E_{e_w}[stencil of the successor]; clipped : successors
    clipped to the box.

    The operator projects successor values onto its lower bound V_lb of V*, so the model is
    exact for node values >= V_lb, which every policy's value satisfies (each interval pays S
    and discounts by at least gamma^tau_max). The recorder returns V_lb itself, which passes
    the projection unchanged, and its contribution is subtracted.
    """
    nodes = spec.nodes()
    references = np.tile(w_hat, (nodes.shape[0], 1))
    lower_bound = float(operator.value_lower_bound(references[:1])[0])
    recorder = _SuccessorRecorder(lower_bound)
    q_lower = operator.q_values(nodes, references, tau[:, None], recorder)[0][:, 0]
    cost = q_lower - operator.discount(tau) * lower_bound
    successors = np.concatenate(recorder.states)  # ordered (node, e_w node), as _q_chunk builds them
    _, e_w_weights = operator.expectation_rule
    m = e_w_weights.size
    indices, weights, outside = multilinear_stencil(spec, successors)
    scale = np.repeat(operator.discount(tau), m) * np.tile(e_w_weights, nodes.shape[0])
    rows = np.repeat(np.arange(nodes.shape[0]), m * 8)
    matrix = scipy.sparse.csr_matrix(((weights * scale[:, None]).ravel(), (rows, indices.ravel())),
                                     shape=(nodes.shape[0], nodes.shape[0]))
    return cost, matrix, int(outside.sum())


@dataclass(frozen=True)
class PolicyEvaluation:
    """Value of a fixed per-node policy on the grid.

    values : (size,) V_pi at the nodes; residual : sup |T_pi V - V| at the returned values;
    error_bound : residual / (1 - max discount), a bound on sup |V - V_pi|; clipped_fraction :
    successors clipped to the box / all successors.
    """

    values: np.ndarray
    residual: float
    error_bound: float
    clipped_fraction: float


def evaluate_policy(operator: BellmanOperator, spec: GridSpec, w_hat, tau, *, tol: float = 1e-3,
                    initial: np.ndarray | None = None, max_sweeps: int = 100_000) -> PolicyEvaluation:
    """Policy evaluation: solve V = c + P V for the per-node intervals ``tau`` (size,) [s].

    A Krylov solve (BiCGSTAB) gives the bulk, then fixed-point sweeps V <- c + P V run until
    residual / (1 - max discount) < tol, so the returned values are within tol of V_pi (of the
    grid model) in the sup norm.
    """
    w_hat = as_batch(w_hat, 2, "segment reference")[0]
    tau = np.asarray(tau, dtype=np.float64)
    if tau.shape != (spec.size,) or not np.isfinite(tau).all():
        raise InvalidInputError(f"need one finite tau per grid node ({spec.size},), got shape {tau.shape}")
    cost, matrix, clipped = policy_model(operator, spec, w_hat, tau)
    contraction = float(operator.discount(tau).max())
    system = scipy.sparse.identity(spec.size, format="csr") - matrix
    start = cost / (1 - contraction) if initial is None else initial
    values, _ = scipy.sparse.linalg.bicgstab(system, cost, x0=start, rtol=1e-12, maxiter=2000)
    if not np.isfinite(values).all():
        values = start
    residual = math.inf
    for _ in range(max_sweeps):
        updated = cost + matrix @ values
        residual = float(np.max(np.abs(updated - values)))
        values = updated
        if residual / (1 - contraction) < tol:
            break
    return PolicyEvaluation(values=values, residual=residual, error_bound=residual / (1 - contraction),
                            clipped_fraction=clipped / (spec.size * operator.quadrature_nodes))


@dataclass(frozen=True)
class GridSolution:
    """Result of :func:`solve`.

    value_fn : the converged grid value (interpolating ``GridValueFunction``).
    policy_fn : states (N, 3) -> tau* (N,) [s], the greedy interval under value_fn.
    tau_star : (size,) tau* at the nodes (the improved policy of the last backup).
    iterations : Bellman backups applied; residual : final sup |M V - V|; residual_history :
    residual per backup; clipped_fraction : successors clipped to the box in the last backup;
    wall_time : [s]; extra["minimiser_miss_history"]: per backup, max (M V - V), how far the
    operator's minimiser fell short of the previous interval (> 0 only where it missed it).
    """

    value_fn: GridValueFunction
    policy_fn: Callable[[np.ndarray], np.ndarray]
    tau_star: np.ndarray
    iterations: int
    residual: float
    residual_history: list
    clipped_fraction: float
    wall_time: float
    w_hat: np.ndarray
    tau_max_value: float
    grid_spec: GridSpec
    settings: BellmanSettings
    method: str
    converged: bool
    extra: dict = field(default_factory=dict)


def solve(problem: ProblemConfig, tau_max, w_hat, grid_spec: GridSpec | None = None, tol: float = 1e-3, *,
          settings: BellmanSettings = REFERENCE_SETTINGS, method: str = "policy_iteration",
          max_iterations: int = 2000, progress: Callable[[int, float], None] | None = None,
          initial_policy: Callable[[np.ndarray], np.ndarray] | None = None) -> GridSolution:
    """Optimal value on the grid for the fixed transmitted reference ``w_hat`` (2,).

    Starts from the evaluated tau_max policy (an upper bound of the optimum), or from
    ``initial_policy`` (states (N, 3) -> tau (N,), e.g. a coarser grid's ``policy_fn``: a warm
    start that saves most backups of a fine grid), and backs up all nodes synchronously until
    sup |M V - V| < tol (``method``: see the module docstring). ``progress(iteration,
    residual)`` is called after every backup (the CLI drives tqdm).
    """
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if not (tol > 0 and math.isfinite(tol)):
        raise ConfigError(f"tol must be a finite number > 0, got {tol!r}")
    spec = grid_spec or GridSpec()
    w_hat = as_batch(w_hat, 2, "segment reference")[0]
    started = time.perf_counter()
    operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=settings)
    nodes = spec.nodes()
    references = np.tile(w_hat, (nodes.shape[0], 1))
    bound = float(operator.bounds(references[:1])[1][0])
    policy = np.full(spec.size, bound)
    if initial_policy is not None:
        lower = float(operator.bounds(references[:1])[0][0])
        policy = np.clip(np.asarray(initial_policy(nodes), dtype=np.float64), lower, bound)
    values = evaluate_policy(operator, spec, w_hat, policy, tol=tol).values
    history: list[float] = []
    missed: list[float] = []
    converged = False
    for iteration in range(1, max_iterations + 1):
        value_fn = GridValueFunction(spec, values)
        backup = operator(nodes, references, value_fn)
        # The operator's minimiser is a grid + local golden search, not an exact min: where it
        # misses a tau it found before, (M V) > V. In policy iteration V = Q(policy; V) exactly,
        # so the previous interval is a candidate too; keeping it where the backup is not
        # better makes the improvement step monotone (Howard's rule) and the iteration settle.
        missed.append(float(np.max(backup.value - values)))
        if method == "policy_iteration":
            better = backup.value < values
            improved = np.where(better, backup.value, values)
            policy = np.where(better, backup.tau_star, policy)
        else:
            improved, policy = backup.value, backup.tau_star
        residual = float(np.max(np.abs(improved - values)))
        history.append(residual)
        if progress is not None:
            progress(iteration, residual)
        values = improved
        if residual < tol:
            converged = True
            break
        if method == "policy_iteration":
            values = evaluate_policy(operator, spec, w_hat, policy, tol=tol, initial=values).values
    final = GridValueFunction(spec, values)
    clipped_fraction = value_fn.clipped / max(value_fn.queries, 1)

    def policy_fn(states: np.ndarray) -> np.ndarray:
        states = as_batch(states, 3, "states")
        return operator(states, np.tile(w_hat, (states.shape[0], 1)), final).tau_star

    return GridSolution(value_fn=final, policy_fn=policy_fn, tau_star=policy, iterations=iteration,
                        residual=residual, residual_history=history, clipped_fraction=clipped_fraction,
                        wall_time=time.perf_counter() - started, w_hat=w_hat, tau_max_value=bound,
                        grid_spec=spec, settings=settings, method=method, converged=converged,
                        extra={"minimiser_miss_history": missed})


class GridPolicy(AdpPolicy):
    """The ADP decision rule (AdpPolicy's minimiser) on the grid reference value of one segment."""

    name = "grid"

    def __init__(self, *, problem: ProblemConfig, tau_max, solution: GridSolution, **kwargs) -> None:
        super().__init__(problem=problem, tau_max=tau_max, value_fn=solution.value_fn, **kwargs)
        self._w_hat = solution.w_hat

    def intervals(self, estimates, w_hat):
        w = as_batch(w_hat, 2, "reference measurements")
        off = ~np.isclose(w, self._w_hat[None, :], rtol=0, atol=1e-12).all(axis=1)
        if off.any():
            row = int(np.flatnonzero(off)[0])
            raise InvalidInputError(f"the grid value belongs to w_hat={self._w_hat.tolist()}, "
                                    f"got {w[row].tolist()} at row {row}")
        return super().intervals(estimates, w)


def segment_states() -> np.ndarray:
    """Reported states (N, 3): small errors x1, x2 in {-1, -0.5, 0, 0.5, 1} m, x3 in {-0.5, 0,
    0.5} rad, plus the case-study initial error and two larger transients."""
    grids = np.meshgrid([-1.0, -0.5, 0.0, 0.5, 1.0], [-1.0, -0.5, 0.0, 0.5, 1.0], [-0.5, 0.0, 0.5], indexing="ij")
    small = np.stack([g.ravel() for g in grids], axis=1)
    extra = np.array([CASE_STUDY_INITIAL_ERROR, (1.5, -1.5, 1.0), (-2.0, 1.0, -1.5)], dtype=np.float64)
    return np.concatenate([small, extra])


def _summary(values: np.ndarray) -> dict:
    return {"mean": float(np.mean(values)), "max": float(np.max(values)), "min": float(np.min(values))}


def compare_to_reference(problem: ProblemConfig, tau_max, value_fn_net: ValueFunction | None,
                         solution: GridSolution, states, *, tol: float = 1e-3) -> dict:
    """Suboptimality of policies against the grid optimum at ``states`` (N, 3) of the segment.

    Every policy is evaluated on the same grid model (:func:`evaluate_policy` with its interval
    at every node); its cost at a state is then one exact step Q(x, pi(x); V_pi). The optimum at
    a state is the backup (M V*)(x). Policies: ``tau_max`` (always the bound), ``grid``
    (AdpPolicy's minimiser on V*: isolates the minimiser's own resolution) and, when
    ``value_fn_net`` is given, ``adp`` (AdpPolicy on the network, as deployed).

    Returns
    -------
    dict with ``states``, ``optimum`` (values, tau), ``policies`` {name: relative excess cost
    (V_pi - V*) / V* at the states (per state, mean, max) and over all nodes, tau / tau_max},
    and ``value_gap`` |V_net - V*| / V* at the states (None without a network).
    """
    states = as_batch(states, 3, "states")
    spec = solution.grid_spec
    operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=solution.settings)
    w_hat = solution.w_hat
    at_states = np.tile(w_hat, (states.shape[0], 1))
    at_nodes = np.tile(w_hat, (spec.size, 1))
    nodes = spec.nodes()
    optimum = operator(states, at_states, solution.value_fn)
    optimum_nodes = solution.value_fn.values
    bound = solution.tau_max_value

    policies: dict[str, tuple[np.ndarray, np.ndarray]] = {
        "tau_max": (np.full(spec.size, bound), np.full(states.shape[0], bound)),
    }
    rules: dict[str, GridPolicy | AdpPolicy] = {"grid": GridPolicy(problem=problem, tau_max=tau_max, solution=solution)}
    if value_fn_net is not None:
        rules["adp"] = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value_fn_net)
    for name, rule in rules.items():
        policies[name] = (rule.intervals(nodes, at_nodes)[0], rule.intervals(states, at_states)[0])

    report: dict = {
        "segment": w_hat.tolist(),
        "tau_max": bound,
        "states": states.tolist(),
        "optimum": {"value": optimum.value.tolist(), "tau": optimum.tau_star.tolist()},
        "policies": {},
        "value_gap": None,
    }
    for name, (tau_nodes, tau_states) in policies.items():
        evaluation = evaluate_policy(operator, spec, w_hat, tau_nodes, tol=tol, initial=optimum_nodes)
        value_pi = GridValueFunction(spec, evaluation.values)
        cost_states = operator.q_values(states, at_states, tau_states[:, None], value_pi)[0][:, 0]
        excess = (cost_states - optimum.value) / optimum.value
        excess_nodes = (evaluation.values - optimum_nodes) / optimum_nodes
        report["policies"][name] = {
            "relative_excess": _summary(excess) | {"per_state": excess.tolist()},
            "relative_excess_all_nodes": _summary(excess_nodes),
            "cost": cost_states.tolist(),
            "tau_over_tau_max": _summary(tau_states / bound),
            "evaluation_error_bound": evaluation.error_bound,
            "clipped_fraction": evaluation.clipped_fraction,
        }
    if value_fn_net is not None:
        net = np.asarray(value_fn_net(np.concatenate([states, at_states], axis=1)), dtype=np.float64)
        grid_value = solution.value_fn(states)
        report["value_gap"] = _summary(np.abs(net - grid_value) / grid_value) | {
            "per_state": (np.abs(net - grid_value) / grid_value).tolist()}
    return report


def box_sensitivity(problem: ProblemConfig, tau_max, w_hat, grid_spec: GridSpec, half_widths, states,
                    tol: float = 1e-3, **solve_kwargs) -> dict:
    """Optimal values at ``states`` for boxes of several half widths at the same node spacing.

    Returns {"half_widths", "values" (per box, per state), "max_relative_difference" of each box
    against the largest, "clipped_fraction" per box}: if the box matters for the reported
    states, the values move with it.
    """
    states = as_batch(states, 3, "states")
    widths = sorted(float(b) for b in half_widths)
    values, clipped, walls = [], [], []
    for width in widths:
        solution = solve(problem, tau_max, w_hat, grid_spec.with_half_width(width), tol, **solve_kwargs)
        operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=solution.settings)
        values.append(operator(states, np.tile(solution.w_hat, (states.shape[0], 1)), solution.value_fn).value)
        clipped.append(solution.clipped_fraction)
        walls.append(solution.wall_time)
    reference = values[-1]
    return {
        "half_widths": widths,
        "values": [v.tolist() for v in values],
        "max_relative_difference": [float(np.max(np.abs(v - reference) / reference)) for v in values],
        "clipped_fraction": clipped,
        "wall_time_s": walls,
    }


@dataclass(frozen=True)
class ClosedLoopResult:
    """Closed loop of one policy on the segment model (exact state, e_w drawn per interval).

    cost : (episodes,) discounted cost from t = 0 to the horizon: tracking_cost + S x
        discounted_transmissions;
    tracking_cost : (episodes,) discounted integral of x'Qx + u'Ru (does not depend on S);
    feedforward_cost : (episodes,) the part of it no sampling policy can change: the discounted
        integral of w_hat' R w_hat, the input cost of following the reference at zero error;
    discounted_transmissions : (episodes,) sum over transmissions of the discount at t_i
        (gamma^t_i per second, or gamma^i per transmission);
    tau_ratio : (transmissions,) every chosen tau / tau_max, all episodes pooled;
    transmission_rate : (episodes,) transmissions per second.
    """

    cost: np.ndarray
    tracking_cost: np.ndarray
    feedforward_cost: np.ndarray
    discounted_transmissions: np.ndarray
    tau_ratio: np.ndarray
    transmission_rate: np.ndarray

    def cost_at(self, sampling_cost: float) -> np.ndarray:
        """(episodes,) the same trajectories' discounted cost had each transmission cost ``sampling_cost``."""
        return self.tracking_cost + sampling_cost * self.discounted_transmissions

    def summary(self) -> dict:
        p10, p50, p90 = np.percentile(self.tau_ratio, [10, 50, 90])
        return {"cost_mean": float(np.mean(self.cost)), "cost_ci95": ci95_half_width(self.cost),
                "tracking_cost_mean": float(np.mean(self.tracking_cost)),
                "tracking_cost_ci95": ci95_half_width(self.tracking_cost),
                "feedforward_cost_mean": float(np.mean(self.feedforward_cost)),
                "tau_over_tau_max": {"p10": float(p10), "p50": float(p50), "p90": float(p90)},
                "transmissions_per_second": float(np.mean(self.transmission_rate)), "episodes": int(self.cost.size)}


def ci95_half_width(samples: np.ndarray) -> float:
    """Half width of the normal 95 % confidence interval of the mean of ``samples`` (NaN below 2)."""
    samples = np.asarray(samples, dtype=np.float64)
    return 1.96 * float(np.std(samples, ddof=1)) / math.sqrt(samples.size) if samples.size > 1 else math.nan


def segment_closed_loop(problem: ProblemConfig, tau_max, w_hat, interval: Callable[[np.ndarray], np.ndarray], *,
                        initial_error=CASE_STUDY_INITIAL_ERROR, episodes: int = 200, horizon: float = 120.0,
                        seed: int = 0, visited: list | None = None) -> ClosedLoopResult:
    """Simulate ``episodes`` closed loops of the segment model under ``interval`` (states (N, 3) -> tau (N,)).

    The model the grid optimum solves, run forward: the controller knows x exactly, holds
    u = control_law(x, w_hat) for tau = interval(x) (clipped to [tau_min, tau_max]), the true
    reference is w_hat - e_w with e_w ~ U(box) drawn afresh per interval, and each transmission
    pays S. Episodes advance together (one batched decision per step). Common random numbers:
    episode k draws its j-th e_w from the same stream for every policy and seed. With gamma =
    0.96 per second, the default 120 s horizon leaves gamma^120 < 1 % of the cost uncounted, so
    the mean cost is comparable to V*(initial_error).

    ``visited``, when given a list, receives the (n, 3) states decided at, one array per
    decision step (the active episodes' states, in episode order).
    """
    if episodes < 2 or not (horizon > 0 and math.isfinite(horizon)):
        raise ConfigError(f"need episodes >= 2 and a finite horizon > 0, got {episodes!r}, {horizon!r}")
    from selftrig_ros.core.dynamics.model import control_law, interval_outcome

    w_hat = as_batch(w_hat, 2, "segment reference")[0]
    operator = BellmanOperator(problem=problem, tau_max=tau_max)
    references = np.tile(w_hat, (episodes, 1))
    lower, upper = (float(b[0]) for b in operator.bounds(references[:1]))
    half = np.asarray(problem.noise.e_w_half_width)
    streams = [np.random.default_rng([seed, k]) for k in range(episodes)]
    x = np.tile(np.asarray(initial_error, dtype=np.float64), (episodes, 1))
    t = np.zeros(episodes)
    tracking = np.zeros(episodes)
    feedforward = np.zeros(episodes)
    transmissions = np.zeros(episodes)
    count = np.zeros(episodes)
    feedforward_rate = float(w_hat ** 2 @ np.asarray(problem.cost.r))
    ratios: list[np.ndarray] = []
    active = np.ones(episodes, dtype=bool)
    while active.any():
        rows = np.flatnonzero(active)
        if visited is not None:
            visited.append(x[rows].copy())
        tau = np.clip(np.asarray(interval(x[rows]), dtype=np.float64), lower, upper)
        e_w = np.array([streams[k].uniform(-1.0, 1.0, 2) for k in rows]) * half
        u = control_law(x[rows], references[rows], problem.gains)
        running, x_end = interval_outcome(x[rows], u, references[rows] - e_w, tau, problem.cost)
        if problem.cost.discounting == "smdp":
            discount = operator.discount(t[rows])
            log_gamma = problem.cost.log_gamma
            feedforward[rows] += discount * feedforward_rate * np.expm1(log_gamma * tau) / log_gamma
        else:
            discount = problem.cost.gamma ** count[rows]
            feedforward[rows] += discount * feedforward_rate * tau
        tracking[rows] += discount * running
        transmissions[rows] += discount
        x[rows] = x_end
        x[rows, 2] = wrap_angle(x_end[:, 2])
        t[rows] += tau
        count[rows] += 1
        ratios.append(tau / upper)
        active[rows] = t[rows] < horizon
    return ClosedLoopResult(cost=tracking + problem.cost.sampling_cost * transmissions, tracking_cost=tracking,
                            feedforward_cost=feedforward, discounted_transmissions=transmissions,
                            tau_ratio=np.concatenate(ratios), transmission_rate=count / t)


def decision_margins(problem: ProblemConfig, tau_max, solution: GridSolution, *, episodes: int = 20,
                     horizon: float = 60.0, burn_in: int = 5, seed: int = 1, points: int = 101,
                     offsets=(0.05, 0.1, 0.2)) -> dict:
    """How flat Q* is in tau where the optimum's closed loop lives: the accuracy a value network needs.

    Runs the optimum's closed loop on the segment model (:func:`segment_closed_loop`,
    ``episodes`` x ``horizon`` s from the case-study error; the first ``burn_in`` decisions of every
    episode, the transient from x(0), are dropped) and at the visited states evaluates
    Q*(x, tau) = Q(x, tau; V*) on ``points`` intervals evenly over [tau_min, tau_max]. Reports, as p10/p50/p90 over the states:

    - ``margin_tau_min``: Q*(tau_min) - min Q*. Q(x, tau -> 0) -> S + V(x), so this is S plus
      ``off_node_residual`` V*(x) - min Q* (>= 0 between nodes, where multilinear interpolation
      lies above its backup; it shrinks as the grid is refined): an approximate V whose
      Bellman residual (M V - V) along the loop exceeds it makes the greedy rule transmit
      again at once. ``tau_min_over_value`` is Q*(tau_min) - V*(x) itself (~S).
    - ``rise`` {offset: Q*(tau* +- offset tau_max) - min Q*} (the smaller side): differences of
      Q that decide tau to within ``offset`` tau_max; value errors whose differences between
      nearby intervals exceed them move the greedy tau that far.

    Also the visited states' spread (|(x1, x2)| p50/p90 [m], |x3| p90 [rad]) and V* there.
    """
    if points < 3 or not offsets or any(not 0 < o < 1 for o in offsets) or burn_in < 0:
        raise ConfigError(f"need points >= 3, offsets in (0, 1) and burn_in >= 0, got {points!r}, {offsets!r}, "
                          f"{burn_in!r}")
    w_hat = solution.w_hat
    policy = GridPolicy(problem=problem, tau_max=tau_max, solution=solution)
    visited: list[np.ndarray] = []

    def interval(x: np.ndarray) -> np.ndarray:
        return policy.intervals(x, np.tile(w_hat, (x.shape[0], 1)))[0]

    segment_closed_loop(problem, tau_max, w_hat, interval, episodes=episodes, horizon=horizon, seed=seed,
                        visited=visited)
    if len(visited) <= burn_in:
        raise ConfigError(f"burn_in {burn_in!r} drops every decision of the {horizon!r} s closed loop")
    states = np.concatenate(visited[burn_in:])
    bound = solution.tau_max_value
    operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=solution.settings)
    references = np.tile(w_hat, (states.shape[0], 1))
    lower = float(operator.bounds(references[:1])[0][0])
    fractions = np.linspace(0.0, 1.0, points)
    taus = lower + (bound - lower) * fractions
    q = operator.q_values(states, references, np.tile(taus, (states.shape[0], 1)), solution.value_fn)[0]
    best = np.argmin(q, axis=1)
    q_min = q[np.arange(states.shape[0]), best]
    value = solution.value_fn(states)

    def percentiles(samples: np.ndarray) -> dict:
        p10, p50, p90 = np.percentile(samples, [10, 50, 90])
        return {"p10": float(p10), "p50": float(p50), "p90": float(p90)}

    rows = np.arange(states.shape[0])
    rise = {}
    for offset in offsets:
        shift = int(round(offset * bound / (bound - lower) / (fractions[1] - fractions[0])))
        left = q[rows, np.clip(best - shift, 0, points - 1)]
        right = q[rows, np.clip(best + shift, 0, points - 1)]
        rise[float(offset)] = percentiles(np.minimum(left, right) - q_min)
    radius = np.hypot(states[:, 0], states[:, 1])
    return {
        "states": int(states.shape[0]),
        "episodes": episodes, "horizon_s": horizon, "burn_in_decisions": burn_in, "seed": seed,
        "radius_m": {"p50": float(np.median(radius)), "p90": float(np.percentile(radius, 90))},
        "heading_p90_rad": float(np.percentile(np.abs(states[:, 2]), 90)),
        "value": percentiles(value),
        "tau_star_over_tau_max": percentiles(taus[best] / bound),
        "margin_tau_min": percentiles(q[:, 0] - q_min),
        "off_node_residual": percentiles(value - q_min),
        "tau_min_over_value": percentiles(q[:, 0] - value),
        "sampling_cost": problem.cost.sampling_cost,
        "rise": rise,
    }


def constant_intervals(tau: float) -> Callable[[np.ndarray], np.ndarray]:
    """The interval rule of periodic sampling: states (N, 3) -> (N,) intervals, all ``tau`` [s]."""
    return lambda states: np.full(states.shape[0], tau)


def closed_loop_comparison(problem: ProblemConfig, tau_max, solution: GridSolution, policies: dict[str, Callable], *,
                           episodes: int = 200, horizon: float = 120.0, seed: int = 0,
                           initial_error=CASE_STUDY_INITIAL_ERROR) -> dict:
    """Closed loops of the grid optimum and of ``policies`` on the segment model, on common random numbers.

    ``policies`` maps names to interval rules states (N, 3) -> tau (N,) (for the segment's w_hat);
    every episode starts from ``initial_error`` (x1 [m], x2 [m], x3 [rad]).
    The optimum is AdpPolicy's minimiser on the grid value (:class:`GridPolicy`). Returns
    {"optimum": summary, "policies": {name: summary | {"excess_over_optimum": mean paired
    relative excess, "excess_ci95": its half width}}}: the paired difference of each episode's
    cost against the optimum's episode with the same e_w stream, relative to the optimum's mean.
    """
    w_hat = solution.w_hat
    grid = GridPolicy(problem=problem, tau_max=tau_max, solution=solution)
    rows = lambda x: np.tile(w_hat, (x.shape[0], 1))  # noqa: E731 (a one-line adapter)
    rules = {"optimum": lambda x: grid.intervals(x, rows(x))[0], **policies}
    runs = {name: segment_closed_loop(problem, tau_max, w_hat, rule, initial_error=initial_error, episodes=episodes,
                                      horizon=horizon, seed=seed)
            for name, rule in rules.items()}
    optimum = runs["optimum"]
    reference = float(np.mean(optimum.cost))
    report: dict = {"optimum": optimum.summary(), "policies": {}, "episodes": episodes, "horizon_s": horizon,
                    "seed": seed, "initial_error": [float(v) for v in initial_error]}
    for name, run in runs.items():
        if name == "optimum":
            continue
        difference = (run.cost - optimum.cost) / reference
        report["policies"][name] = run.summary() | {"excess_over_optimum": float(np.mean(difference)),
                                                    "excess_ci95": ci95_half_width(difference)}
    return report


def spacing_study(problem: ProblemConfig, tau_max, w_hat, grid_spec: GridSpec, factors, states, *, tol: float = 1e-3,
                  episodes: int = 100, horizon: float = 120.0, seed: int = 0,
                  progress: Callable[[str], None] | None = None) -> tuple[dict, GridSolution]:
    """Solve on ``grid_spec`` refined by each of ``factors`` (ascending), each warm-started from the last.

    Returns ({"levels": [{shape, spacing, largest_spacing, iterations, wall_time_s, value (at
    ``states``), closed_loop (the optimum's closed-loop summary)}], "value_change": max relative
    change of V at the states between the last two levels, "closed_loop_change": relative change
    of the optimum's closed-loop cost between them}, the finest solution). A reference optimum
    is converged in its spacing when both changes are small against the differences it is used
    to judge.
    """
    states = as_batch(states, 3, "states")
    levels = []
    solution = None
    for factor in sorted(float(f) for f in factors):
        spec = grid_spec.refined(factor)
        if progress is not None:
            progress(f"grid {spec.shape}")
        solution = solve(problem, tau_max, w_hat, spec, tol,
                         initial_policy=None if solution is None else solution.policy_fn)
        operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=solution.settings)
        value = operator(states, np.tile(solution.w_hat, (states.shape[0], 1)), solution.value_fn).value
        loop = closed_loop_comparison(problem, tau_max, solution, {}, episodes=episodes, horizon=horizon, seed=seed)
        levels.append({"factor": factor, "shape": list(spec.shape), "spacing": list(spec.spacing),
                       "largest_spacing": list(spec.largest_spacing), "iterations": solution.iterations,
                       "converged": solution.converged, "wall_time_s": solution.wall_time,
                       "value": value.tolist(), "closed_loop": loop["optimum"]})
    if solution is None:
        raise ConfigError("spacing_study needs at least one refinement factor")
    report: dict = {"levels": levels, "value_change": None, "closed_loop_change": None}
    if len(levels) > 1:
        last, before = np.asarray(levels[-1]["value"]), np.asarray(levels[-2]["value"])
        report["value_change"] = float(np.max(np.abs(last - before) / last))
        cost_last, cost_before = levels[-1]["closed_loop"]["cost_mean"], levels[-2]["closed_loop"]["cost_mean"]
        report["closed_loop_change"] = float(abs(cost_last - cost_before) / cost_last)
    return report, solution
