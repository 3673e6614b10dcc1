"""Triggering policies behind one interface: decide(estimate, reference measurement) -> Decision.

Every policy returns the held input u = control_law(x_hat, w_hat) with the interval tau until
the next transmission, never above tau_max (the stability bound the paper relies on).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings, RegionalValue, ValueFunction
from selftrig_ros.core.dp.compiled_decision import CompiledDecision
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.dynamics.model import control_law, flow, interval_outcome
from selftrig_ros.core.validation import as_batch


@dataclass(frozen=True)
class Decision:
    """One triggering decision.

    tau : interval until the next transmission [s], tau_min <= tau <= tau_max.
    tau_max : the stabilising bound at this reference [s].
    u : (2,) input (v [m/s], w [rad/s]) to hold until then.
    expected_cost : the policy's predicted cost-to-go Q(tau) (NaN when it has no model).
    """

    tau: float
    tau_max: float
    u: np.ndarray
    expected_cost: float = float("nan")
    info: dict = field(default_factory=dict)


class Policy(Protocol):
    name: str

    def decide(self, estimate: np.ndarray, w_hat: np.ndarray) -> Decision: ...


def until_reference_change(t: float, tau: float, changes, tau_min: float) -> float:
    """``tau`` shortened so that the next transmission is the first one at or after the next
    announced change of the reference.

    A self-triggered policy chooses tau on a model in which the reference stays within the e_w
    box of the transmitted one; a planned switch of the reference breaks that, and the robot
    would keep the old input for the rest of the interval. A planner that announces its changes
    lets the controller transmit at each one (not the paper's scheme).

    Parameters
    ----------
    t : time of this transmission [s]; tau : the policy's interval [s] (>= tau_min).
    changes : increasing times [s] at which the reference changes.
    tau_min : the shortest interval [s].
    (All four in one unit: seconds as floats, or integer nanoseconds, which are exact.)

    Returns
    -------
    The interval [s]: ``tau`` when no change lies in (t, t + tau); else the time to the first
    one, at least ``tau_min``, and rounded up so that t + interval does not fall short of it.
    """
    for change in changes:
        if change <= t:
            continue
        if change >= t + tau:
            return tau
        interval = max(change - t, tau_min)
        while t + interval < change:  # the subtraction can round t + (change - t) below change
            interval = float(np.nextafter(interval, np.inf))
        return interval
    return tau


def held_input(problem: ProblemConfig, estimate, w_hat) -> np.ndarray:
    """u = control_law(x_hat, w_hat) (2,): what every policy holds; it does not depend on tau, so a
    controller can send it before the (slower) decision on the interval."""
    return _inputs(problem, estimate, w_hat)[2]


def _inputs(problem: ProblemConfig, estimate, w_hat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = as_batch(estimate, 3, "estimate")
    w = as_batch(w_hat, 2, "reference measurement")
    return x, w, control_law(x, w, problem.gains)[0]


class TauMaxPolicy:
    """Pure self-triggering: always wait the full stabilising interval tau_max."""

    name = "tau_max"

    def __init__(self, *, problem: ProblemConfig, tau_max) -> None:
        self._problem = problem
        self._tau_max = tau_max

    def decide(self, estimate, w_hat) -> Decision:
        x, w, u = _inputs(self._problem, estimate, w_hat)
        bound = float(self._tau_max(w)[0])
        return Decision(tau=bound, tau_max=bound, u=u)


class PeriodicPolicy:
    """Periodic sampling at a fixed ``period``, clipped to tau_max (reported in info)."""

    name = "periodic"

    def __init__(self, *, problem: ProblemConfig, tau_max, period: float) -> None:
        if not (np.isfinite(period) and period >= problem.tau_min):
            raise ConfigError(f"period must be >= tau_min={problem.tau_min}, got {period!r}")
        self._problem = problem
        self._tau_max = tau_max
        self.period = float(period)

    def decide(self, estimate, w_hat) -> Decision:
        x, w, u = _inputs(self._problem, estimate, w_hat)
        bound = float(self._tau_max(w)[0])
        return Decision(tau=min(self.period, bound), tau_max=bound, u=u, info={"clipped": self.period > bound})


@dataclass(frozen=True)
class TrainedReferences:
    """The transmitted references a value was trained on: within ``half_width`` (max norm) of one
    of ``points`` (K, 2) (v_r [m/s], w_r [rad/s]) (core.models.trained_references reads them from a
    model card). A value fitted at one segment says nothing about another: a decision whose w_hat
    lies outside says so in its ``info``."""

    points: np.ndarray
    half_width: float

    def covers(self, w_hat: np.ndarray) -> bool:
        """Whether the reference (2,) lies in the trained set (1e-9 of rounding allowed)."""
        distance = np.abs(np.asarray(w_hat, dtype=np.float64).reshape(1, 2) - self.points).max(axis=1)
        return bool(distance.min() <= self.half_width + 1e-9)


class AdpPolicy:
    """The paper's policy: tau* = argmin over [tau_min, tau_max] of Q(x_hat, w_hat, tau; V).

    One decision is two vectorised evaluations of the Q curve (a coarse grid, then a fine grid
    in the bracket around the coarse minimum): each evaluation batches every tau, e_w node and
    time node in one call, whereas a golden-section search would pay the per-call overhead once
    per iteration.

    When every piece of ``value_fn`` has a compiled kernel (the mlp, quadratic_residual,
    polynomial, grid_value and cost_bank approximators, bare or behind the lower-bound wrappers), :meth:`decide` makes its
    one state's decision in one compiled call (core.dp.compiled_decision), equal to
    :meth:`intervals` on that row up to rounding; the kernels are loaded (or, on an empty numba
    cache, compiled) here, by one decision, so that the first real one is not slow. Any other
    value function, and :meth:`intervals` always, use numpy. A
    :class:`~selftrig_ros.core.dp.bellman.RegionalValue` (a cost bank with a grid far field)
    has one compiled decision per piece, chosen by the state's region; a decision on the far
    piece says so in its ``info`` (``{"far_field": True}``), and one at a reference outside
    ``trained_references`` (when given) too (``"off_trained_references"``).
    """

    name = "adp"

    def __init__(self, *, problem: ProblemConfig, tau_max, value_fn: ValueFunction,
                 coarse_points: int = 16, fine_points: int = 8, settings: BellmanSettings | None = None,
                 trained_references: TrainedReferences | None = None) -> None:
        if coarse_points < 3 or fine_points < 2:
            raise ConfigError(f"need coarse_points >= 3 and fine_points >= 2, got {coarse_points}, {fine_points}")
        self._problem = problem
        self._operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=settings)
        self._value_fn = value_fn
        self._trained_references = trained_references
        self._coarse = np.linspace(0.0, 1.0, coarse_points)
        self._fine = np.linspace(0.0, 1.0, fine_points + 2)[1:-1]
        # A RegionalValue decides on one piece per state, each on its own compiled decision.
        self._region = value_fn if isinstance(value_fn, RegionalValue) else None
        self._compiled = CompiledDecision.of(self._operator, value_fn if self._region is None else self._region.near,
                                             self._coarse, self._fine)
        self._far_compiled = (None if self._region is None else
                              CompiledDecision.of(self._operator, self._region.far, self._coarse, self._fine))
        if self._compiled is not None:
            domain = problem.domain
            self.decide(np.zeros(3), np.array([np.mean(domain.v_r_range), np.mean(domain.w_r_range)]))

    @property
    def compiled(self) -> bool:
        """Whether :meth:`decide` runs on the compiled kernels (both pieces', for a RegionalValue)."""
        return self._compiled is not None and (self._region is None or self._far_compiled is not None)

    def q_curve(self, x: np.ndarray, w: np.ndarray, taus: np.ndarray, value_floor: np.ndarray | None = None) -> np.ndarray:
        return self._operator.q_values(x, w, taus[None, :], self._value_fn, value_floor)[0][0]

    def intervals(self, estimates, w_hat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The decision rule batched over states (what ``decide`` does for one row), in numpy.

        Parameters
        ----------
        estimates : (N, 3) state estimates; w_hat : (N, 2) transmitted references.

        Returns
        -------
        tau : (N,) chosen intervals [s]; q : (N,) Q(tau); tau_max : (N,) bounds [s].
        """
        x = as_batch(estimates, 3, "estimates")
        w = as_batch(w_hat, 2, "reference measurements")
        if x.shape[0] != w.shape[0]:
            raise ConfigError(f"estimates and references differ in length: {x.shape[0]} vs {w.shape[0]}")
        lower, upper = self._operator.bounds(w)
        floor = self._operator.value_lower_bound(w, upper)
        coarse = lower[:, None] + (upper - lower)[:, None] * self._coarse[None, :]
        q_coarse = self._operator.q_values(x, w, coarse, self._value_fn, floor)[0]
        rows = np.arange(x.shape[0])
        best = np.argmin(q_coarse, axis=1)
        left = coarse[rows, np.maximum(best - 1, 0)][:, None]
        right = coarse[rows, np.minimum(best + 1, coarse.shape[1] - 1)][:, None]
        fine = left + (right - left) * self._fine[None, :]
        q_fine = self._operator.q_values(x, w, fine, self._value_fn, floor)[0]
        taus = np.concatenate([coarse, fine], axis=1)
        qs = np.concatenate([q_coarse, q_fine], axis=1)
        pick = np.argmin(qs, axis=1)
        return taus[rows, pick], qs[rows, pick], upper

    def decide(self, estimate, w_hat) -> Decision:
        x, w, u = _inputs(self._problem, estimate, w_hat)
        far = self._region is not None and not self._region.inside(x)[0]
        info = {"far_field": True} if far else {}
        if self._trained_references is not None and not self._trained_references.covers(w[0]):
            info["off_trained_references"] = True
        compiled = self._far_compiled if far else self._compiled
        if compiled is None:
            tau, q, upper = self.intervals(x, w)
            return Decision(tau=float(tau[0]), tau_max=float(upper[0]), u=u, expected_cost=float(q[0]), info=info)
        lower, upper = self._operator.bounds(w)
        floor = self._operator.value_lower_bound(w, upper)
        tau_star, q_star, _clipped = compiled.interval(x[0], w[0], u, float(lower[0]), float(upper[0]), float(floor[0]))
        return Decision(tau=tau_star, tau_max=float(upper[0]), u=u, expected_cost=q_star, info=info)


class EventPolicy:
    """Relative-threshold event triggering (Tabuada 2007), with an absolute floor.

    Transmit at the first t where ||x(t_i) - x(t)|| >= sigma ||x(t)|| + epsilon. The sensor
    cannot evaluate the rule here (it only samples on request), so the controller evaluates it
    on its model's prediction (nominal reference, e_w = 0) at a fine ``check_period``: the
    self-triggered implementation of the event rule. The floor epsilon avoids the Zeno-like
    collapse of a purely relative rule when x is near 0 and measurement noise dominates.
    """

    name = "event"

    def __init__(self, *, problem: ProblemConfig, tau_max, sigma: float = 0.5, epsilon: float = 0.05,
                 check_period: float = 1e-3) -> None:
        if not (sigma > 0 and epsilon >= 0 and check_period > 0):
            raise ConfigError(f"need sigma > 0, epsilon >= 0, check_period > 0, got {sigma}, {epsilon}, {check_period}")
        self._problem = problem
        self._tau_max = tau_max
        self.sigma, self.epsilon, self.check_period = float(sigma), float(epsilon), float(check_period)

    def decide(self, estimate, w_hat) -> Decision:
        x, w, u = _inputs(self._problem, estimate, w_hat)
        bound = float(max(self._tau_max(w)[0], self._problem.tau_min))
        times = np.arange(self._problem.tau_min, bound + 1e-12, self.check_period)
        predicted = flow(x, u[None, :], w, times[None, :])[0]
        gap = predicted - x
        gap[:, 2] = np.angle(np.exp(1j * gap[:, 2]))
        triggered = np.linalg.norm(gap, axis=1) >= self.sigma * np.linalg.norm(predicted, axis=1) + self.epsilon
        tau = float(times[np.argmax(triggered)]) if triggered.any() else bound
        return Decision(tau=tau, tau_max=bound, u=u)


class RolloutPolicy:
    """One-step lookahead with Monte-Carlo rollouts of a base policy (a stronger, slower reference).

    For each candidate tau on a grid: draw ``samples`` e_w realisations (constant per interval,
    as in the DP model), simulate the interval, then follow ``base`` for ``horizon`` further
    transmissions with fresh e_w draws, and close with gamma^T V(x_T). The candidate with the
    lowest mean cost wins. Common random numbers across candidates reduce the variance of the
    comparison.
    """

    name = "rollout"

    def __init__(self, *, problem: ProblemConfig, tau_max, value_fn: ValueFunction, base: Policy,
                 rng: np.random.Generator, candidates: int = 12, samples: int = 32, horizon: int = 3) -> None:
        if candidates < 2 or samples < 1 or horizon < 0:
            raise ConfigError(f"need candidates >= 2, samples >= 1, horizon >= 0, got {candidates}, {samples}, {horizon}")
        self._problem = problem
        self._tau_max = tau_max
        self._value_fn = value_fn
        self._base = base
        self._rng = rng
        self._candidates, self._samples, self._horizon = candidates, samples, horizon

    def _interval(self, x, w, u, tau, e_w):
        return interval_outcome(x, u, w - e_w, tau, self._problem.cost)

    def decide(self, estimate, w_hat) -> Decision:
        x, w, u = _inputs(self._problem, estimate, w_hat)
        cost = self._problem.cost
        bound = float(max(self._tau_max(w)[0], self._problem.tau_min))
        taus = np.linspace(self._problem.tau_min, bound, self._candidates)
        half = np.asarray(self._problem.noise.e_w_half_width)
        draws = self._rng.uniform(-half, half, size=(self._horizon + 1, self._samples, 2))
        totals = np.empty(self._candidates)
        for k, tau in enumerate(taus):
            state = np.repeat(x, self._samples, axis=0)
            ref = np.repeat(w, self._samples, axis=0)
            hold = control_law(state, ref, self._problem.gains)
            elapsed = np.zeros(self._samples)
            running, state = self._interval(state, ref, hold, np.full(self._samples, tau), draws[0])
            total = running + cost.sampling_cost
            elapsed += tau
            for step in range(1, self._horizon + 1):
                decisions = [self._base.decide(s, r) for s, r in zip(state, ref)]
                step_tau = np.array([d.tau for d in decisions])
                hold = np.array([d.u for d in decisions])
                running, state = self._interval(state, ref, hold, step_tau, draws[step])
                total += np.exp(cost.log_gamma * elapsed) * (running + cost.sampling_cost)
                elapsed += step_tau
            features = np.concatenate([state, ref], axis=1)
            total += np.exp(cost.log_gamma * elapsed) * self._value_fn(features)
            totals[k] = total.mean()
        pick = int(np.argmin(totals))
        return Decision(tau=float(taus[pick]), tau_max=bound, u=u, expected_cost=float(totals[pick]))


POLICY_NAMES = ("adp", "tau_max", "periodic", "event", "rollout")


def make_policy(name: str, *, problem: ProblemConfig, tau_max, value_fn: ValueFunction | None = None,
                period: float = 0.3, event_sigma: float = 0.5, event_epsilon: float = 0.05,
                rng: np.random.Generator | None = None, trained_references: TrainedReferences | None = None) -> Policy:
    """Build a policy by name (one of :data:`POLICY_NAMES`).

    ``adp`` and ``rollout`` need ``value_fn`` (``trained_references``: AdpPolicy's); ``rollout`` also an ``rng``.
    """
    if name == "tau_max":
        return TauMaxPolicy(problem=problem, tau_max=tau_max)
    if name == "periodic":
        return PeriodicPolicy(problem=problem, tau_max=tau_max, period=period)
    if name == "event":
        return EventPolicy(problem=problem, tau_max=tau_max, sigma=event_sigma, epsilon=event_epsilon)
    if name in ("adp", "rollout"):
        if value_fn is None:
            raise ConfigError(f"policy {name!r} needs a value function (a trained model)")
        adp = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value_fn, trained_references=trained_references)
        if name == "adp":
            return adp
        if rng is None:
            raise ConfigError("policy 'rollout' needs an rng")
        return RolloutPolicy(problem=problem, tau_max=tau_max, value_fn=value_fn, base=adp, rng=rng)
    raise ConfigError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")
