"""Trade-off sweep against the optimum: transmissions per second, tracking cost and total cost over S.

The headline part runs on the segment model of :mod:`core.dp.reference_optimum` (one constant
reference w_hat, default (1, 1); exact state at every transmission; e_w drawn afresh per interval;
each transmission pays S): the model the grid optimum solves, so the optimum is a real lower
bound there (up to its grid) and every policy can be measured against it. For every sampling cost
S in ``s_values`` (log-spaced, all inside the value network's trained range):

- ``optimum``: the grid optimum of the segment at S (:func:`core.dp.reference_optimum.solve`, one
  solve per S, warm-started from the previous S's greedy policy), acted on with the ADP decision
  rule (AdpPolicy's minimiser on the grid value), so the two differ only in the value function;
- ``adp``: the ONE sampling-cost-conditioned network bound to S
  (``SamplingCostConditionedValue.with_sampling_cost``), same decision rule.

The S-independent baselines run once each: ``tau_max`` (pure self-triggering), ``periodic`` (one
point per period T, clipped to tau_max) and ``event`` (one point per relative threshold sigma,
absolute floor epsilon; the self-triggered implementation of EventPolicy, batched by
:func:`event_intervals`). Their trajectories do not depend on S, so their total cost at every S
is ``ClosedLoopResult.cost_at(S)`` of the one run. ``rollout`` is not swept: RolloutPolicy
decides one row at a time with 12 candidates x 32 samples x 3 base decisions (about a second
per decision), i.e. hours per point at 100 episodes x 120 s.

Common random numbers: every policy runs ``segment_closed_loop`` with the same seed, so episode k
draws the same e_w stream under every policy (the j-th interval of episode k sees the same e_w
whatever its length); differences ADP - optimum are paired episode by episode.

Every mean comes with a 95 % Student-t interval (core.evaluation.monte_carlo.summarise).

Point order (documented, tests rely on it): optimum by ascending S, adp by ascending S, tau_max,
periodic by ascending period, event by ascending sigma.

An optional second part (``case_study_episodes > 0``) runs the particle-filter case study
(core.evaluation.monte_carlo.evaluate, common random numbers) for ADP at each S and the same baselines, as
the old sweep did; there is no optimum to compare against there.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from selftrig_ros.core.dp.bellman import BellmanOperator
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, ConfigTypeError
from selftrig_ros.core.evaluation.monte_carlo import Summary, _json_safe, evaluate, summarise
from selftrig_ros.core.dynamics.model import control_law, flow
from selftrig_ros.core.policies import AdpPolicy, EventPolicy, PeriodicPolicy, TauMaxPolicy
from selftrig_ros.core.dp.grid import GridSpec
from selftrig_ros.core.dp.reference_optimum import ClosedLoopResult, constant_intervals, segment_closed_loop, solve
from selftrig_ros.core.evaluation.simulation import CASE_STUDY_INITIAL_ERROR, EpisodeConfig
from selftrig_ros.core.validation import as_batch

FAMILIES = ("optimum", "adp", "tau_max", "periodic", "event")
DEFAULT_S_VALUES = tuple(float(f"{v:.3g}") for v in np.logspace(-3, 2, 11))
"""1e-3 ... 1e2, two per decade."""
DEFAULT_GRID = GridSpec(shape=(25, 25, 24), half_width=4.0, position_scale=0.3, heading_scale=2.0)
"""The warped reference grid of the real sweep (about 1-2 minutes per S on an idle core)."""


def _values(name: str, values, minimum: float, strict: bool) -> tuple[float, ...]:
    try:
        numbers = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if not numbers:
        raise ConfigError(f"{name} is empty")
    for v in numbers:
        if not math.isfinite(v) or v < minimum or (strict and v == minimum):
            relation = ">" if strict else ">="
            raise ConfigError(f"{name} entries must be finite and {relation} {minimum:g}, got {v!r}")
    if len(set(numbers)) != len(numbers):
        raise ConfigError(f"{name} lists a value twice: {values!r}")
    return tuple(sorted(numbers))


@dataclass(frozen=True, kw_only=True)
class ParetoConfig:
    """Settings of a sweep (value lists are sorted ascending on construction).

    s_values : sampling costs S > 0 [cost units per transmission] of the optimum and ADP points.
    periods : periods T [s] of the periodic baselines (clipped to tau_max).
    event_sigmas : relative thresholds sigma > 0 of the event-triggered baselines.
    event_epsilon : their absolute floor epsilon >= 0 [m, rad].
    episodes : closed-loop episodes per policy (>= 2).
    horizon : episode length [s] (120 s leaves gamma^120 < 1 % of the discount weight out).
    seed : seed of the e_w streams (episode k draws from (seed, k) under every policy).
    w_hat : the segment's reference (v_r [m/s], w_r [rad/s]).
    initial_error : x(0) of every episode.
    grid : the reference optimum's grid; tol : its stopping tolerance (sup |M V - V|).
    warm_start : start each S's solve from the previous S's greedy policy.
    case_study_episodes : > 0 adds the particle-filter case study (core.evaluation.monte_carlo) with that
        many episodes; 0 skips it.
    """

    s_values: tuple[float, ...] = DEFAULT_S_VALUES
    periods: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2, 0.4, 0.6)
    event_sigmas: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
    event_epsilon: float = 0.05
    episodes: int = 100
    horizon: float = 120.0
    seed: int = 0
    w_hat: tuple[float, float] = (1.0, 1.0)
    initial_error: tuple[float, float, float] = CASE_STUDY_INITIAL_ERROR
    grid: GridSpec = DEFAULT_GRID
    tol: float = 1e-3
    warm_start: bool = True
    case_study_episodes: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "s_values", _values("s_values", self.s_values, 0.0, strict=True))
        object.__setattr__(self, "periods", _values("periods", self.periods, 0.0, strict=True))
        object.__setattr__(self, "event_sigmas", _values("event_sigmas", self.event_sigmas, 0.0, strict=True))
        for name, minimum in (("episodes", 2), ("seed", 0), ("case_study_episodes", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name, strict in (("event_epsilon", False), ("horizon", True), ("tol", True)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0 or (strict and value == 0):
                raise ConfigError(f"{name} must be a finite number {'>' if strict else '>='} 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name, size in (("w_hat", 2), ("initial_error", 3)):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (size,) or not np.isfinite(value).all():
                raise ConfigError(f"{name} must be {size} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if not isinstance(self.grid, GridSpec):
            raise ConfigTypeError(f"grid must be a GridSpec, got {type(self.grid).__name__}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ParetoPoint:
    """One policy of the sweep (one closed-loop run of ``episodes`` episodes).

    family : one of :data:`FAMILIES`.
    value : the swept parameter: S (optimum, adp), period T [s] (periodic), sigma (event); NaN for tau_max.
    label : unique name, e.g. "adp_S=0.01", "periodic_T=0.1", "event_sigma=0.5", "tau_max".
    transmission_rate : transmissions per second [1/s].
    tracking_cost : discounted integral of x'Qx + u'Ru over the horizon [cost units] (S-independent).
    total_cost : J = tracking_cost + S x discounted transmissions at each S of ``total_cost_s``:
        the point's own S for optimum/adp, every swept S for the S-independent baselines.
    tau_ratio : p10, p50, p90 and mean of tau / tau_max over all decisions (pooled episodes).
    """

    family: str
    value: float
    label: str
    transmission_rate: Summary
    tracking_cost: Summary
    total_cost_s: tuple[float, ...]
    total_cost: tuple[Summary, ...]
    tau_ratio: dict

    def cost_at(self, sampling_cost: float) -> Summary:
        """The total cost Summary at ``sampling_cost`` (one of ``total_cost_s``)."""
        for s, summary in zip(self.total_cost_s, self.total_cost):
            if math.isclose(s, sampling_cost, rel_tol=1e-12, abs_tol=0.0):
                return summary
        raise ConfigError(f"point {self.label} has no total cost at S={sampling_cost!r} "
                          f"(it has {', '.join(f'{s:g}' for s in self.total_cost_s)})")

    def to_dict(self) -> dict[str, Any]:
        return {"family": self.family, "value": self.value, "label": self.label,
                "transmission_rate": self.transmission_rate.to_dict(), "tracking_cost": self.tracking_cost.to_dict(),
                "total_cost": [{"sampling_cost": s} | c.to_dict() for s, c in zip(self.total_cost_s, self.total_cost)],
                "tau_over_tau_max": self.tau_ratio}


@dataclass(frozen=True)
class ParetoResult:
    """The sweep: points (module docstring order), paired ADP - optimum differences, solver records.

    runs : label -> the ClosedLoopResult of the point (per-episode arrays; not serialised).
    paired : per S, ADP - optimum on common random numbers (total cost at S, tracking cost,
        transmission rate), Summaries of the per-episode differences; empty without a network.
    optimum_gap : per S, optimum - best baseline at S (the baseline with the lowest mean J at S),
        paired per episode: <= 0 within its interval (plus ``horizon_tolerance``, see
        :func:`horizon_tolerance`) is what optimality on the segment model claims.
    solves : per S, the grid solve (iterations, residual, converged, clipped fraction, wall time).
    case_study : the optional particle-filter part (None when skipped).
    """

    config: ParetoConfig
    tau_max_value: float
    points: tuple[ParetoPoint, ...]
    runs: Mapping[str, ClosedLoopResult]
    paired: tuple[dict, ...]
    optimum_gap: tuple[dict, ...]
    solves: tuple[dict, ...]
    wall_time: float
    network: dict | None = None
    case_study: dict | None = None

    def family(self, name: str) -> tuple[ParetoPoint, ...]:
        return tuple(p for p in self.points if p.family == name)

    def point(self, label: str) -> ParetoPoint:
        for p in self.points:
            if p.label == label:
                return p
        raise KeyError(label)

    def baselines(self) -> tuple[ParetoPoint, ...]:
        return tuple(p for p in self.points if p.family in ("tau_max", "periodic", "event"))

    def tau_ratio_by_s(self, family: str) -> dict[str, list[float]]:
        """{"s", "p10", "p50", "p90"} of tau / tau_max of ``family`` ("adp" or "optimum") by ascending S."""
        members = self.family(family)
        return {"s": [p.value for p in members], **{q: [p.tau_ratio[q] for p in members] for q in ("p10", "p50", "p90")}}

    def to_dict(self) -> dict[str, Any]:
        return _json_safe({
            "model": "segment: constant reference w_hat, exact state at transmissions, e_w ~ U(box) per interval",
            "config": self.config.to_dict(),
            "tau_max_s": self.tau_max_value,
            "order": "optimum by ascending S, adp by ascending S, tau_max, periodic by ascending period, "
                     "event by ascending sigma",
            "confidence": 0.95,
            "points": [p.to_dict() for p in self.points],
            "adp_minus_optimum": list(self.paired),
            "optimum_minus_best_baseline": list(self.optimum_gap),
            "tau_over_tau_max_by_s": {name: self.tau_ratio_by_s(name) for name in ("optimum", "adp")
                                      if self.family(name)},
            "optimum_solves": list(self.solves),
            "network": self.network,
            "case_study": self.case_study,
            "wall_time_s": self.wall_time,
            "note": "differences are paired per episode on common random numbers (same e_w stream per episode); "
                    "baselines' total cost at S is cost_at(S) of one run (their trajectories do not depend on S)",
        })


def with_sampling_cost(problem: ProblemConfig, sampling_cost: float) -> ProblemConfig:
    return dataclasses.replace(problem, cost=dataclasses.replace(problem.cost, sampling_cost=float(sampling_cost)))


def event_intervals(policy: EventPolicy, problem: ProblemConfig, tau_max, states, w_hat) -> np.ndarray:
    """EventPolicy.decide(...).tau for every row at once: states (N, 3), w_hat (N, 2) -> tau (N,) [s].

    The same rule on the same check times (tau_min, tau_min + check_period, ... up to each row's
    tau_max): transmit at the first check time where the nominal prediction x(t) (e_w = 0) has
    moved ||x(t_i) - x(t)|| >= sigma ||x(t)|| + epsilon away from x(t_i), else at tau_max.
    """
    x = as_batch(states, 3, "states")
    w = as_batch(w_hat, 2, "reference measurements")
    u = control_law(x, w, problem.gains)
    bound = np.maximum(np.asarray(tau_max(w), dtype=np.float64), problem.tau_min)
    times = np.arange(problem.tau_min, float(bound.max()) + 1e-12, policy.check_period)
    predicted = flow(x, u, w, np.broadcast_to(times, (x.shape[0], times.size)))
    gap = predicted - x[:, None, :]
    gap[..., 2] = np.angle(np.exp(1j * gap[..., 2]))
    triggered = np.linalg.norm(gap, axis=2) >= policy.sigma * np.linalg.norm(predicted, axis=2) + policy.epsilon
    triggered &= times[None, :] <= bound[:, None] + 1e-12
    first = np.argmax(triggered, axis=1)
    return np.where(triggered.any(axis=1), times[first], bound)


def _point(family: str, value: float, label: str, run: ClosedLoopResult, s_values) -> ParetoPoint:
    p10, p50, p90 = np.percentile(run.tau_ratio, [10, 50, 90])
    return ParetoPoint(family=family, value=float(value), label=label, transmission_rate=summarise(run.transmission_rate),
                       tracking_cost=summarise(run.tracking_cost), total_cost_s=tuple(float(s) for s in s_values),
                       total_cost=tuple(summarise(run.cost_at(s)) for s in s_values),
                       tau_ratio={"p10": float(p10), "p50": float(p50), "p90": float(p90),
                                  "mean": float(np.mean(run.tau_ratio))})


def _paired(first: ClosedLoopResult, second: ClosedLoopResult, sampling_cost: float) -> dict:
    return {"total_cost": summarise(first.cost_at(sampling_cost) - second.cost_at(sampling_cost)).to_dict(),
            "tracking_cost": summarise(first.tracking_cost - second.tracking_cost).to_dict(),
            "transmission_rate": summarise(first.transmission_rate - second.transmission_rate).to_dict()}


def horizon_tolerance(problem: ProblemConfig, horizon: float, sampling_cost: float) -> float | None:
    """S gamma^horizon: what one transmission just before the horizon adds to a truncated cost.

    Two policies whose transmission times differ slightly (e.g. one first interval 5 % shorter)
    can differ by one transmission inside [0, horizon] although their infinite-horizon costs are
    equal; comparisons of truncated costs hold up to this much per episode. None for the
    per-transmission discount (no bound in seconds).
    """
    if problem.cost.discounting != "smdp":
        return None
    return float(sampling_cost * math.exp(problem.cost.log_gamma * horizon))


def sweep_units(config: ParetoConfig, with_network: bool = True) -> int:
    """Units of work :func:`pareto_sweep` reports to ``progress``: per S a solve, its closed loop
    and (with a network) ADP's, then one per baseline, plus one for the case study."""
    per_s = 3 if with_network else 2
    return (per_s * len(config.s_values) + 1 + len(config.periods) + len(config.event_sigmas)
            + (1 if config.case_study_episodes else 0))


def check_network(network, s_values) -> None:
    """ConfigError unless ``network`` is conditioned on S and trained for every S in ``s_values`` (named)."""
    trained = getattr(network, "sampling_cost_range", None)
    if trained is None or not hasattr(network, "with_sampling_cost"):
        raise ConfigError("the sweep needs a value network conditioned on the sampling cost "
                          "(trained with sampling_cost_range); this one is trained for a single S")
    low, high = trained
    for s in s_values:
        if not low <= s <= high:
            raise ConfigError(f"S={s:g} lies outside the range the value network was trained for, [{low:g}, {high:g}]")


def pareto_sweep(
    *,
    problem: ProblemConfig,
    tau_max,
    config: ParetoConfig,
    network=None,
    progress: Callable[[str], None] | None = None,
) -> ParetoResult:
    """Run the sweep of the module docstring.

    Parameters
    ----------
    problem : the problem; its sampling cost is replaced by each S (Q, R, gamma, gains, noise kept).
    tau_max : tau_max provider shared by every policy.
    config : the sweep settings.
    network : a sampling-cost-conditioned value network (``with_sampling_cost(S).predict``,
        ``sampling_cost_range``), e.g. from core.models.load_value_network; None = no ADP points.
    progress : called with a short description after each unit of work (:func:`sweep_units`).

    Raises
    ------
    ConfigError
        A network that is not conditioned on S, or an S outside its trained range (named).
    """
    if not isinstance(problem, ProblemConfig):
        raise ConfigTypeError(f"problem must be a ProblemConfig, got {type(problem).__name__}")
    if not isinstance(config, ParetoConfig):
        raise ConfigTypeError(f"config must be a ParetoConfig, got {type(config).__name__}")
    if network is not None:
        check_network(network, config.s_values)
    report = progress or (lambda text: None)
    started = time.perf_counter()
    w_hat = np.asarray(config.w_hat, dtype=np.float64)
    bound = float(BellmanOperator(problem=problem, tau_max=tau_max).bounds(w_hat[None, :])[1][0])

    def closed_loop(interval: Callable[[np.ndarray], np.ndarray], problem_s: ProblemConfig = problem) -> ClosedLoopResult:
        return segment_closed_loop(problem_s, tau_max, w_hat, interval, initial_error=config.initial_error,
                                   episodes=config.episodes, horizon=config.horizon, seed=config.seed)

    def adp_rule(problem_s: ProblemConfig, value_fn) -> Callable[[np.ndarray], np.ndarray]:
        policy = AdpPolicy(problem=problem_s, tau_max=tau_max, value_fn=value_fn)
        return lambda states: policy.intervals(states, np.tile(w_hat, (states.shape[0], 1)))[0]

    runs: dict[str, ClosedLoopResult] = {}
    optimum_points: list[ParetoPoint] = []
    adp_points: list[ParetoPoint] = []
    solves: list[dict] = []
    previous = None
    for s in config.s_values:
        problem_s = with_sampling_cost(problem, s)
        solution = solve(problem_s, tau_max, w_hat, config.grid, config.tol,
                         initial_policy=previous.policy_fn if (previous is not None and config.warm_start) else None)
        previous = solution
        solves.append({"sampling_cost": s, "iterations": solution.iterations, "residual": solution.residual,
                       "converged": solution.converged, "clipped_fraction": solution.clipped_fraction,
                       "wall_time_s": solution.wall_time, "warm_started": bool(config.warm_start and len(solves))})
        report(f"solved S={s:g}")
        label = f"optimum_S={s:g}"
        runs[label] = closed_loop(adp_rule(problem_s, solution.value_fn), problem_s)
        optimum_points.append(_point("optimum", s, label, runs[label], (s,)))
        report(f"optimum S={s:g}")
        if network is not None:
            label = f"adp_S={s:g}"
            runs[label] = closed_loop(adp_rule(problem_s, network.with_sampling_cost(s).predict), problem_s)
            adp_points.append(_point("adp", s, label, runs[label], (s,)))
            report(f"adp S={s:g}")

    baseline_points = []
    runs["tau_max"] = closed_loop(constant_intervals(bound))
    baseline_points.append(_point("tau_max", math.nan, "tau_max", runs["tau_max"], config.s_values))
    report("tau_max")
    for period in config.periods:
        label = f"periodic_T={period:g}"
        runs[label] = closed_loop(constant_intervals(min(period, bound)))
        baseline_points.append(_point("periodic", period, label, runs[label], config.s_values))
        report(label)
    for sigma in config.event_sigmas:
        label = f"event_sigma={sigma:g}"
        rule = EventPolicy(problem=problem, tau_max=tau_max, sigma=sigma, epsilon=config.event_epsilon)
        runs[label] = closed_loop(lambda states: event_intervals(
            rule, problem, tau_max, states, np.tile(w_hat, (states.shape[0], 1))))
        baseline_points.append(_point("event", sigma, label, runs[label], config.s_values))
        report(label)

    paired = tuple({"sampling_cost": s, **_paired(runs[f"adp_S={s:g}"], runs[f"optimum_S={s:g}"], s)}
                   for s in config.s_values) if network is not None else ()
    gaps = []
    for s in config.s_values:
        best = min(baseline_points, key=lambda p: p.cost_at(s).mean)
        gaps.append({"sampling_cost": s, "best_baseline": best.label,
                     "horizon_tolerance": horizon_tolerance(problem, config.horizon, s),
                     **_paired(runs[f"optimum_S={s:g}"], runs[best.label], s)})

    case_study = None
    if config.case_study_episodes:
        case_study = case_study_sweep(problem=problem, tau_max=tau_max, config=config, network=network)
        report("case study")
    network_info = None if network is None else {"sampling_cost_range": list(network.sampling_cost_range)}
    return ParetoResult(config=config, tau_max_value=bound, points=tuple(optimum_points + adp_points + baseline_points),
                        runs=runs, paired=paired, optimum_gap=tuple(gaps), solves=tuple(solves),
                        wall_time=time.perf_counter() - started, network=network_info, case_study=case_study)


def case_study_sweep(*, problem: ProblemConfig, tau_max, config: ParetoConfig, network=None,
                     episode_config: EpisodeConfig | None = None) -> dict:
    """The particle-filter case study (core.evaluation.monte_carlo.evaluate, common random numbers) over the sweep.

    ADP at every S (the conditioned network bound to S, deciding on the filter estimate) and the
    baselines (tau_max, periodic per T, event per sigma), ``config.case_study_episodes`` episodes
    each. The episodes are evaluated with S = 1, so the ``sampling_cost`` metric is the discounted
    transmission count n and J at any S is tracking + S n (the trajectories do not depend on the S
    of the evaluation). Returns a JSON-able dict: per policy the tracking cost, transmission rate
    and J at each S (its own S for ADP, every S for the baselines), each with a 95 % interval.
    """
    episode_config = EpisodeConfig() if episode_config is None else episode_config
    policies: dict[str, Any] = {}
    own: dict[str, tuple[float, ...]] = {}
    if network is not None:
        for s in config.s_values:
            name = f"adp_S={s:g}"
            policies[name] = AdpPolicy(problem=with_sampling_cost(problem, s), tau_max=tau_max,
                                       value_fn=network.with_sampling_cost(s).predict)
            own[name] = (s,)
    policies["tau_max"] = TauMaxPolicy(problem=problem, tau_max=tau_max)
    for period in config.periods:
        policies[f"periodic_T={period:g}"] = PeriodicPolicy(problem=problem, tau_max=tau_max, period=period)
    for sigma in config.event_sigmas:
        policies[f"event_sigma={sigma:g}"] = EventPolicy(problem=problem, tau_max=tau_max, sigma=sigma,
                                                         epsilon=config.event_epsilon)
    unit = with_sampling_cost(problem, 1.0)
    evaluation = evaluate(problem=unit, policies=policies, config=episode_config, episodes=config.case_study_episodes,
                          seed=config.seed)
    rows = []
    for name in policies:
        metrics = evaluation.metrics[name]
        tracking = np.asarray(metrics["tracking_cost"])
        transmissions = np.asarray(metrics["sampling_cost"])  # discounted count: evaluated at S = 1
        rows.append({"policy": name, "tracking_cost": summarise(tracking).to_dict(),
                     "transmission_rate": summarise(metrics["transmission_rate"]).to_dict(),
                     "total_cost": [{"sampling_cost": s} | summarise(tracking + s * transmissions).to_dict()
                                    for s in own.get(name, config.s_values)]})
    return _json_safe({"episodes": config.case_study_episodes, "horizon_s": episode_config.horizon,
                       "model": "case study: reference schedule, particle filter, lossy sensor (core.evaluation.simulation)",
                       "policies": rows})
