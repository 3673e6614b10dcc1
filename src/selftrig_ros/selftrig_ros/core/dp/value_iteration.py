"""Approximate value iteration with online fitting (paper III-C, III-D, Remarks 3-4).

One step i: draw a batch of states x' at random from C_x x the reference box, compute the
targets (M V^i)(x') with the Bellman operator on the current iterate, and fit V^i toward them
(one ``fit_step``: online learning, Remark 3) giving V^{i+1}. Stop when
||V^{i+1} - V^i||_s < epsilon on ``patience`` consecutive steps (Remark 4), the sup norm taken
over a fixed probe set drawn once from the same distribution.

States are drawn from a mixture: a fraction ``near_fraction`` uniformly in a box of
``near_half_width`` around the origin (where the closed loop spends its time and where the
value's shape decides tau*), the rest uniformly on all of C_x.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np
import torch

from selftrig_ros.core.dp.approximators import ValueApproximator, desired_properties, make_approximator
from selftrig_ros.core.dp.bellman import BellmanOperator, BellmanSettings, FlooredValue, RegionalValue
from selftrig_ros.core.config import ProblemConfig, from_mapping
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.validation import as_batch

if TYPE_CHECKING:  # the module loads numba; the policies import it when they compile
    from selftrig_ros.core.dp.kernels import ReferenceValue

BASELINES = ("sampling_lower_bound", "none")
STOPPING_RULES = ("value_change", "greedy_intervals")
METHODS = ("value_iteration", "lspi")
EVALUATION_FITS = ("fit_step", "least_squares")


def _sampling_boxes(boxes: Any) -> tuple[tuple[float, float, float], ...]:
    """``sampling_boxes`` as float triples, or ConfigError naming the bad entry."""
    if isinstance(boxes, (str, bytes)) or not isinstance(boxes, (list, tuple)):
        raise ConfigError(f"sampling_boxes must be a list of (share, x_half_width, heading_half_width), got {boxes!r}")
    checked = []
    for box in boxes:
        try:
            share, half_width, heading = (float(v) for v in box)
        except (TypeError, ValueError):
            raise ConfigError(f"sampling_boxes entry {box!r} must be (share, x_half_width, heading_half_width)") from None
        if not (share > 0 and half_width > 0 and 0 < heading <= math.pi and math.isfinite(share + half_width)):
            raise ConfigError(f"sampling_boxes entry {box!r} needs share > 0, x_half_width > 0 and "
                              f"heading_half_width in (0, pi]")
        checked.append((share, half_width, heading))
    return tuple(checked)


@dataclass(frozen=True, kw_only=True)
class TrainingConfig:
    """Arguments of a value-iteration run (CleanRL style: every knob in one place)."""

    seed: int = 0
    """Seeds the state sampler, the approximator's initialisation and the property probes."""
    method: str = "value_iteration"
    """"value_iteration": approximate value iteration, the paper's scheme (with the variants below:
    fitted steps, modified policy iteration, a tau_max evaluation first). "lspi": least-squares
    policy iteration (Lagoudakis and Parr 2003, on V rather than Q: the model is known) for an
    approximator linear in its coefficients (kind polynomial): each step evaluates the greedy
    policy of the current value *exactly on the basis*, by one linear solve (LSTD) on a batch,
    instead of one backup toward it; the first policy is periodic ``lspi_start_period``. A step is
    a policy iteration; the stopping rule is "greedy_intervals" checked every step. Where the
    greedy interval is short, value iteration contracts by only gamma^tau per backup, and its
    fitting noise has to stay below S, the decision margin (0.1% of V at S = 0.001): LSTD has
    neither problem (docs/vi_tradeoff.md, "LSPI")."""
    lspi_start_period: float = 0.0
    """method lspi: the period [s] of the first policy evaluated, clipped to [tau_min, tau_max]
    (0 = tau_max). A real policy, so its value is above V*, near where the greedy step goes."""
    batch_size: int = 512
    """States x' drawn per value-iteration step."""
    max_steps: int = 3000
    """Give up (and report non-convergence) after this many steps."""
    stopping: str = "value_change"
    """The stopping rule. "value_change" (paper, Remark 4): the sup-norm change of V over the probe
    set stays below ``epsilon`` on ``patience`` consecutive steps. "greedy_intervals": every
    ``check_every`` steps the greedy tau / tau_max is computed on the probe set, and the run stops
    when its p10, p50 and p90 (of each sampling cost's states, for a network conditioned on S)
    have each moved by less than ``interval_tolerance`` since the last check on ``patience``
    consecutive checks. Where Q is flat in tau (the tradeoff preset), V can
    still drift slowly by more than any useful epsilon while the decisions it makes have settled,
    and the decisions are what the controller uses."""
    epsilon: float = 1.0
    """Stopping threshold on the sup-norm change over the probe set (paper: 1)."""
    patience: int = 10
    """Consecutive steps (value_change) or checks (greedy_intervals) below the threshold needed to stop (paper: N = 10)."""
    interval_tolerance: float = 0.01
    """Threshold of the greedy_intervals rule on the change of each tau / tau_max percentile."""
    check_every: int = 25
    """Steps between two checks of the greedy_intervals rule."""
    probe_states: int = 1000
    """Size of the fixed probe set of the stopping rule and the final Bellman residual."""
    sampling_boxes: tuple = ()
    """() = the two-part mixture of ``near_fraction``, ``near_half_width`` and ``near_heading``.
    Otherwise (share, x_half_width [m], heading_half_width [rad]) boxes: each state is drawn
    uniformly in one of them (chosen with probability share / sum of shares), |x1|, |x2| <=
    min(x_half_width, the domain's), |x3| <= heading_half_width (<= pi). Nested boxes concentrate
    the batch where the closed loop lives while the outer ones anchor the far field."""
    near_fraction: float = 0.9
    """Share of each batch drawn near the origin."""
    near_half_width: float = 5.0
    """Half width [m] of the near-origin box for x1, x2."""
    reference_points: tuple = ()
    """() = transmitted references w_hat = (v_r, w_r) uniform on the Domain box. Otherwise (v_r, w_r)
    points: each state's reference is one of them (chosen uniformly) plus a uniform offset within
    +-``reference_spread`` (clipped to the box): the references the robot will be sent. The
    network is then trained, and valid, near those references only."""
    reference_spread: float = 0.3
    """Half width [m/s, rad/s] of the offsets around ``reference_points``."""
    near_heading: float = math.pi
    """Half width [rad] of x3 in the near-origin box (pi: any heading). Where the closed loop lives
    the heading error is a few tenths of a radian too; with headings uniform on (-pi, pi] and
    references uniform on their box, a batch of 2048 holds about one state within 0.3 m / 0.3
    rad / 0.3 m/s of (0, 0, 0, 1, 1), and where V is not flat (the tradeoff preset) the net never
    learns the shape that decides tau there."""
    step_decay: float = 150.0
    """Step-size schedule lr_i = lr / (1 + i / step_decay) (Robbins-Monro): the online fits
    average out the sampling noise instead of chasing each batch, so the stopping rule can hold.
    Adam's step near a noisy fixed point scales with lr, not with the batch, so this schedule
    sets the floor of the sup-norm change, and a fast decay can satisfy the rule before V has
    converged: measured with seed 0, 300 still changes V by ~1-3 after 3000 steps; 50 stops at
    step 942 with V 20% above the grid optimum on the (1, 1) segment; 150 stops at step 2307,
    3.1% below it (the 3000-step network with 300: 2.9% below)."""
    properties_every: int = 50
    """Measure the Desired Properties (i)-(iii) every this many steps."""
    checkpoint_every: int = 100
    """Write a resumable checkpoint every this many steps (when a path is given)."""
    fits_per_step: int = 1
    """``fit_step`` calls on each batch and its targets. 1 is the paper's online learning (Remark 3:
    one small update toward each backup). More make every step a fitted value iteration: the
    targets M V^i are computed once, from the frozen iterate, and regressed on until the fit
    holds, so V^{i+1} ~ M V^i on the batch instead of a fraction of the way there. Where the
    greedy intervals are short the backup contracts by only gamma^tau per step, and an online
    update that moves V a fraction of the way per step does not outrun its own fitting noise."""
    improve_every: int = 0
    """0 = value iteration: the targets are (M V^i)(x) = min over tau of Q(x, tau; V^i). k > 0 =
    modified policy iteration: the intervals are the greedy ones of a copy of V frozen every k
    steps (policy improvement), the targets Q(x, tau_pi(x); V^i) at those intervals (fitted
    policy evaluation). The minimum of noisy Q estimates is biased low, and where the greedy
    tau ~ tau_min the backup contracts by only gamma^tau_min, so value iteration accumulates that
    bias into values far below V* (measured on the tradeoff preset: 1/3 of the grid optimum at
    the origin, with tau ~ tau_min chosen everywhere); an evaluation target has no minimum in
    it, so every iterate stays the value of an actual policy, >= V* up to the fitting error."""
    double_estimator: bool = False
    """Two networks, each fitted on its own batches (double Q-learning, van Hasselt 2010): the
    targets of one are Q(x, tau; twin) at the interval tau that is greedy for itself, so the
    error that made tau look best is not the error it is valued with. The minimum over tau of
    one network's noisy Q is biased low, and the backup amplifies a per-step bias b into
    b / (1 - gamma^tau) (~30 near the origin on the tradeoff preset)."""
    evaluation_steps: int = 0
    """Steps of fitted policy evaluation of the tau_max policy before value iteration starts
    (targets Q(x, tau_max(w_hat); V) instead of min over tau): V^0 = V_{tau_max} >= V*, so value
    iteration starts from above, where greedy intervals are long and the backup contracts by
    gamma^tau, instead of climbing from the lower bound, where a greedy tau ~ tau_min contracts
    by only gamma^tau_min (0.9996 per backup for 0.01 s: the fitted iteration stalls there and
    the minimum's bias toward under-estimated successors accumulates). 0 = start at V_lb plus
    the network's initialisation, as the paper does. The step-size schedule restarts when value
    iteration begins; the stopping rule applies to value iteration only."""
    evaluation_fit: str = "fit_step"
    """How the evaluation steps fit their targets: "fit_step" (the approximator's own step, like
    every other step) or "least_squares" (approximators with a quadratic part, kind
    quadratic_residual: its exact weighted least-squares solve, ``fit_quadratic``; the evaluation
    of a policy is then one linear solve per batch instead of a slow descent)."""
    approximator: dict = field(default_factory=lambda: {"kind": "mlp", "output_offset": 0.0, "output_scale": 100.0,
                                                        "position_scale": 2.0, "lr": 1e-3, "steps_per_fit": 5})
    """Approximator configuration for make_approximator (with the baseline it learns the excess
    over V_lb: a few units near the origin, hundreds far out; the asinh position warp puts
    resolution where the loop lives)."""
    baseline: str = "sampling_lower_bound"
    """V = V_lb(w_hat) + approximator, V_lb = S / (1 - gamma^tau_max(w_hat)) the provable lower
    bound of V*: the reference dependence through tau_max is exact instead of learned ("none":
    the approximator is V itself)."""
    bellman: BellmanSettings = field(default_factory=lambda: BellmanSettings(tau_grid=10, refine_starts=1, golden_iterations=8))
    """Bellman operator settings used for the targets."""
    sampling_cost_range: tuple[float, ...] = ()
    """() = train for the problem's sampling cost S. (S_lo, S_hi) = one network V(x, w_hat, S)
    over every S in the range (the approximator gets S as a sixth input, see MLPSettings): each
    batch is split into ``cost_groups`` equal groups, each backed up at its own S drawn
    log-uniformly from the range (Q and R stay the problem's; the policy depends on S/q only)."""
    cost_groups: int = 8
    """Distinct sampling costs per batch (and on the probe set) when ``sampling_cost_range`` is set."""

    def __post_init__(self) -> None:
        for name in ("batch_size", "max_steps", "patience", "probe_states", "properties_every", "checkpoint_every",
                     "fits_per_step", "check_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        object.__setattr__(self, "sampling_cost_range", tuple(float(v) for v in self.sampling_cost_range))
        if self.sampling_cost_range and not (len(self.sampling_cost_range) == 2
                                             and 0 < self.sampling_cost_range[0] < self.sampling_cost_range[1]
                                             and math.isfinite(self.sampling_cost_range[1])):
            raise ConfigError(f"sampling_cost_range must be () or (S_lo, S_hi) with 0 < S_lo < S_hi, "
                              f"got {self.sampling_cost_range!r}")
        if self.sampling_cost_range and self.baseline != "sampling_lower_bound":
            raise ConfigError("a network conditioned on the sampling cost needs baseline 'sampling_lower_bound'")
        if not isinstance(self.cost_groups, int) or self.cost_groups < 1:
            raise ConfigError(f"cost_groups must be a positive integer, got {self.cost_groups!r}")
        if not isinstance(self.improve_every, int) or self.improve_every < 0:
            raise ConfigError(f"improve_every must be an integer >= 0, got {self.improve_every!r}")
        if self.improve_every and self.double_estimator:
            raise ConfigError("improve_every and double_estimator are two different ways to pick the intervals a "
                              "target is valued at; use one")
        if not isinstance(self.evaluation_steps, int) or self.evaluation_steps < 0:
            raise ConfigError(f"evaluation_steps must be an integer >= 0, got {self.evaluation_steps!r}")
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not (isinstance(self.lspi_start_period, (int, float)) and self.lspi_start_period >= 0):
            raise ConfigError(f"lspi_start_period must be a number >= 0 [s], got {self.lspi_start_period!r}")
        if self.method == "lspi" and (self.sampling_cost_range or self.stopping != "greedy_intervals"):
            raise ConfigError("method lspi trains a value for one sampling cost (no sampling_cost_range) and stops "
                              f"on greedy_intervals, got sampling_cost_range {self.sampling_cost_range!r}, stopping "
                              f"{self.stopping!r}")
        if self.stopping not in STOPPING_RULES:
            raise ConfigError(f"stopping must be one of {', '.join(STOPPING_RULES)}, got {self.stopping!r}")
        if not (isinstance(self.interval_tolerance, (int, float)) and 0 < self.interval_tolerance < 1):
            raise ConfigError(f"interval_tolerance must lie in (0, 1), got {self.interval_tolerance!r}")
        if self.evaluation_fit not in EVALUATION_FITS:
            raise ConfigError(f"evaluation_fit must be one of {', '.join(EVALUATION_FITS)}, got {self.evaluation_fit!r}")
        object.__setattr__(self, "sampling_boxes", _sampling_boxes(self.sampling_boxes))
        if not self.step_decay > 0:
            raise ConfigError(f"step_decay must be > 0, got {self.step_decay!r}")
        if self.baseline not in BASELINES:
            raise ConfigError(f"baseline must be one of {', '.join(BASELINES)}, got {self.baseline!r}")
        points = tuple(tuple(float(v) for v in point) for point in self.reference_points)
        if any(len(point) != 2 for point in points) or not self.reference_spread >= 0:
            raise ConfigError(f"reference_points must be (v_r, w_r) pairs and reference_spread >= 0, got "
                              f"{self.reference_points!r}, {self.reference_spread!r}")
        object.__setattr__(self, "reference_points", points)
        if not (self.near_heading > 0):
            raise ConfigError(f"near_heading must be > 0, got {self.near_heading!r}")
        if not (self.epsilon > 0 and 0.0 <= self.near_fraction <= 1.0 and self.near_half_width > 0):
            raise ConfigError(f"invalid epsilon/near_fraction/near_half_width: {self.epsilon}, {self.near_fraction}, {self.near_half_width}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def training_config(mapping: Mapping[str, Any] | None = None, overrides: Sequence[str] = ()) -> TrainingConfig:
    """A TrainingConfig from a mapping (a training YAML) plus ``KEY=VALUE`` overrides.

    Keys are TrainingConfig fields; ``approximator`` entries are merged over the default
    approximator of the same kind, ``bellman`` is a BellmanSettings block. Overrides address
    nested entries with dots (``approximator.output_scale=10``, ``bellman.tau_grid=12``) and
    take YAML values (``sampling_cost_range=[0.001, 1000]``).

    Raises
    ------
    ConfigError
        Unknown keys (named, with the known ones), values that are not YAML or invalid.
    """
    import yaml

    merged: dict[str, Any] = {key: dict(value) if isinstance(value, Mapping) else value
                              for key, value in dict(mapping or {}).items()}
    for text in overrides:
        if not isinstance(text, str) or "=" not in text:
            raise ConfigError(f"training override {text!r} must have the form KEY=VALUE, e.g. max_steps=2000")
        key, _, raw = text.partition("=")
        path = [part.strip() for part in key.strip().split(".")]
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError(f"training override {key.strip()}: value {raw!r} is not valid YAML") from None
        if len(path) == 1:
            merged[path[0]] = value
        elif len(path) == 2 and path[0] in ("approximator", "bellman"):
            merged.setdefault(path[0], {})[path[1]] = value
        else:
            raise ConfigError(f"unknown training key {key.strip()!r} (nested keys live under approximator. or bellman.)")
    fields = {f.name for f in dataclasses.fields(TrainingConfig)}
    unknown = sorted(set(merged) - fields)
    if unknown:
        raise ConfigError(f"unknown training keys: {', '.join(map(str, unknown))} (known: {', '.join(sorted(fields))})")
    if "approximator" in merged:
        given = merged["approximator"]
        if not isinstance(given, Mapping):
            raise ConfigError(f"training approximator must be a mapping, got {given!r}")
        default = TrainingConfig().approximator
        base = default if given.get("kind", default["kind"]) == default["kind"] else {}
        merged["approximator"] = {**base, **given}
    if "bellman" in merged:
        merged["bellman"] = from_mapping(BellmanSettings, merged["bellman"])
    for key in ("sampling_cost_range",):
        if key in merged and not isinstance(merged[key], (list, tuple)):
            raise ConfigError(f"training {key} must be a list, got {merged[key]!r}")
    try:
        return TrainingConfig(**merged)
    except TypeError as exc:
        raise ConfigError(f"invalid training configuration: {exc}") from None


class _BaselinedValue:
    """What a value with a baseline delegates to its ``inner`` approximator (whose state and config
    are saved; the model card records the baseline)."""

    inner: ValueApproximator
    _width: int = 5
    _feature_name = "features"

    def _floor(self, features: np.ndarray) -> np.ndarray:
        """The baseline at validated rows (N, width)."""
        raise NotImplementedError

    def fit_step(self, features: np.ndarray, targets: np.ndarray) -> float:
        features = as_batch(features, self._width, self._feature_name)
        return self.inner.fit_step(features, np.asarray(targets, dtype=np.float64) - self._floor(features))

    def fit_quadratic(self, features: np.ndarray, targets: np.ndarray) -> float:
        """The inner approximator's least-squares solve on the excess (kind quadratic_residual only)."""
        features = as_batch(features, self._width, self._feature_name)
        return _fit_quadratic(self.inner, features, np.asarray(targets, dtype=np.float64) - self._floor(features))

    def state_dict(self):
        return self.inner.state_dict()

    def load_state_dict(self, state) -> None:
        self.inner.load_state_dict(state)

    def config(self) -> dict:
        return self.inner.config()

    def set_step_scale(self, scale: float) -> None:
        self.inner.set_step_scale(scale)


class LowerBoundedValue(_BaselinedValue):
    """V(f) = V_lb(w_hat) + inner(f): an approximator that learns the excess over the lower bound.

    Implements the ValueApproximator protocol by delegation; ``predict`` is a
    :class:`~selftrig_ros.core.dp.bellman.FlooredValue`, so Bellman operators for the same problem
    and tau_max provider skip the per-successor lookup of V_lb. The saved state and config are
    the inner approximator's (the model card records the baseline, see core.models.load_value_network).
    """

    def __init__(self, inner: ValueApproximator, *, problem: ProblemConfig, tau_max) -> None:
        self.inner = inner
        self.kind = inner.kind
        self.problem = problem
        self.tau_max = tau_max
        self.predict = decision_value(inner, lambda piece: piece.predict, problem=problem, tau_max=tau_max)
        self._bounds = BellmanOperator(problem=problem, tau_max=tau_max)

    def _floor(self, features: np.ndarray) -> np.ndarray:
        return self._bounds.value_lower_bound(features[:, 3:])

    def clone(self) -> "LowerBoundedValue":
        return LowerBoundedValue(self.inner.clone(), problem=self.problem, tau_max=self.tau_max)


def decision_value(inner, excess_of: Callable[[Any], Any], *, problem: ProblemConfig,
                   tau_max) -> FlooredValue | RegionalValue:
    """V = V_lb + excess_of(inner) as a FlooredValue; for an approximator with a far field (a
    cost bank's, a far_field network's) the RegionalValue of its two pieces, each floored, in its
    near region at the problem's S (core.dp.bellman.RegionalValue: each decides in its region)."""
    if not getattr(inner, "has_far_field", False):
        return FlooredValue(excess_of(inner), problem=problem, tau_max=tau_max)
    near, far = (FlooredValue(excess_of(piece), problem=problem, tau_max=tau_max)
                 for piece in (inner.near_field(), inner.far_field()))
    return RegionalValue(near, far, inner.near_region(problem.cost.sampling_cost))


class _ExcessAtSamplingCost:
    """A network conditioned on S answering for one S: (N, 5) features -> (N,) excess, cost units
    (an object rather than a closure, so that a policy can ask it for its compiled kernel)."""

    def __init__(self, inner: ValueApproximator, sampling_cost: float) -> None:
        self.inner = inner
        self.sampling_cost = sampling_cost

    def __call__(self, features: np.ndarray) -> np.ndarray:
        features = as_batch(features, 5, "features")
        return self.inner.predict(np.column_stack([features, np.full(features.shape[0], self.sampling_cost)]))

    def at_reference(self, w_hat: np.ndarray) -> ReferenceValue | None:
        """The excess at one reference packed for the kernels (the inner approximator's
        ``at_reference`` at this S), or None when the inner one has no kernel."""
        at_reference = getattr(self.inner, "at_reference", None)
        return None if at_reference is None else at_reference(w_hat, self.sampling_cost)


class SamplingCostConditionedValue(_BaselinedValue):
    """V(x, w_hat; S) = S V_lb1(w_hat) + inner(x, w_hat, S): one network for a range of sampling costs.

    V_lb1 = 1 / (1 - gamma^tau_max) is the lower bound per unit S (V_lb is linear in S), so the
    net learns only the excess, which stays of the order of the tracking cost at every S while V
    itself spans S / (1 - gamma^tau_max) over the range. ``predict`` takes the usual (N, 5)
    features and answers for the sampling cost of ``problem`` (a FlooredValue, so Bellman
    operators and policies use it like any single-S network; for a bank with a far field a
    RegionalValue of two FlooredValues, the members near the loop and the grids beyond); :meth:`with_sampling_cost` binds
    another S in the trained range (the controller's runtime ``sampling_cost``);
    :meth:`fit_step` and :meth:`predict_conditioned` take (N, 6) rows whose last column is S.
    """

    _width = 6
    _feature_name = "features (x1, x2, x3, v_r, w_r, sampling cost)"

    def __init__(self, inner: ValueApproximator, *, problem: ProblemConfig, tau_max) -> None:
        low, high = inner.settings.sampling_cost_range  # type: ignore[attr-defined]
        self.sampling_cost_range = (float(low), float(high))
        check_sampling_cost(problem.cost.sampling_cost, self.sampling_cost_range)
        self.inner = inner
        self.kind = inner.kind
        self.problem = problem
        self.tau_max = tau_max
        cost = problem.cost.sampling_cost
        self.predict = decision_value(inner, lambda piece: _ExcessAtSamplingCost(piece, cost), problem=problem,
                                      tau_max=tau_max)
        self._unit = FlooredValue(_ExcessAtSamplingCost(inner, cost), problem=_with_sampling_cost(problem, 1.0),
                                  tau_max=tau_max)

    def with_sampling_cost(self, sampling_cost: float) -> "SamplingCostConditionedValue":
        """The same network answering for another S (validated against the trained range); shares the weights."""
        return SamplingCostConditionedValue(self.inner, problem=_with_sampling_cost(self.problem, sampling_cost),
                                            tau_max=self.tau_max)

    def _floor(self, features: np.ndarray) -> np.ndarray:
        return features[:, 5] * self._unit.lower_bound(features[:, 3:5])

    def predict_conditioned(self, features: np.ndarray) -> np.ndarray:
        """V at rows (N, 6) = (x1, x2, x3, v_r, w_r, S)."""
        features = as_batch(features, 6, self._feature_name)
        return self._floor(features) + self.inner.predict(features)

    def clone(self) -> "SamplingCostConditionedValue":
        return SamplingCostConditionedValue(self.inner.clone(), problem=self.problem, tau_max=self.tau_max)


def check_sampling_cost(sampling_cost: float, trained_range: tuple[float, float]) -> float:
    """``sampling_cost`` if it lies in the network's trained range, else ConfigError naming both."""
    low, high = trained_range
    if not (isinstance(sampling_cost, (int, float)) and math.isfinite(sampling_cost) and low <= sampling_cost <= high):
        raise ConfigError(f"sampling_cost {sampling_cost!r} lies outside the range the value network was trained "
                          f"for, [{low:g}, {high:g}]")
    return float(sampling_cost)


def _with_sampling_cost(problem: ProblemConfig, sampling_cost: float) -> ProblemConfig:
    return dataclasses.replace(problem, cost=dataclasses.replace(problem.cost, sampling_cost=float(sampling_cost)))


def with_baseline(inner: ValueApproximator, baseline: str, operator: BellmanOperator) -> ValueApproximator:
    if baseline not in BASELINES:
        raise ModelFileError(f"unknown value baseline {baseline!r} (known: {', '.join(BASELINES)})")
    conditioned = bool(getattr(getattr(inner, "settings", None), "sampling_cost_range", ()))
    if conditioned:
        if baseline != "sampling_lower_bound":
            raise ModelFileError("a network conditioned on the sampling cost needs the 'sampling_lower_bound' baseline")
        return SamplingCostConditionedValue(inner, problem=operator.problem, tau_max=operator.tau_max)
    if baseline == "none":
        return inner
    return LowerBoundedValue(inner, problem=operator.problem, tau_max=operator.tau_max)


@dataclass
class TrainingResult:
    approximator: ValueApproximator
    converged: bool
    steps: int
    wall_time: float
    final_change: float
    bellman_residual: dict
    desired_properties: dict
    history: dict


def sample_states(rng: np.random.Generator, count: int, problem: ProblemConfig, config: TrainingConfig) -> np.ndarray:
    """Features (count, 5) = (x1, x2, x3, v_r, w_r) from the training distribution."""
    domain = problem.domain
    if config.sampling_boxes:
        boxes = np.asarray(config.sampling_boxes)
        part = rng.choice(boxes.shape[0], size=count, p=boxes[:, 0] / boxes[:, 0].sum())
        half = np.minimum(boxes[part, 1], domain.x_half_width)
        x12 = rng.uniform(-1.0, 1.0, (count, 2)) * half[:, None]
        x3 = rng.uniform(-1.0, 1.0, count) * boxes[part, 2]
        return np.column_stack([x12, x3, _sample_references(rng, count, domain, config)])
    near = rng.random(count) < config.near_fraction
    half = np.where(near, min(config.near_half_width, domain.x_half_width), domain.x_half_width)
    x12 = rng.uniform(-1.0, 1.0, (count, 2)) * half[:, None]
    if config.near_heading >= math.pi:
        x3 = rng.uniform(-math.pi, math.pi, count)
    else:
        x3 = rng.uniform(-1.0, 1.0, count) * np.where(near, config.near_heading, math.pi)
    return np.column_stack([x12, x3, _sample_references(rng, count, domain, config)])


def _sample_references(rng: np.random.Generator, count: int, domain, config: TrainingConfig) -> np.ndarray:
    """(count, 2) references w_hat = (v_r, w_r) of the training distribution."""
    if config.reference_points:
        points = np.asarray(config.reference_points, dtype=np.float64)[rng.integers(0, len(config.reference_points), count)]
        offsets = rng.uniform(-config.reference_spread, config.reference_spread, (count, 2))
        v_r = np.clip(points[:, 0] + offsets[:, 0], *domain.v_r_range)
        w_r = np.clip(points[:, 1] + offsets[:, 1], *domain.w_r_range)
    else:
        (v_lo, v_hi), (w_lo, w_hi) = domain.v_r_range, domain.w_r_range
        v_r = rng.uniform(v_lo, v_hi, count)
        w_r = rng.uniform(w_lo, w_hi, count)
    return np.column_stack([v_r, w_r])


def bellman_targets(operator: BellmanOperator, features: np.ndarray, value: ValueApproximator):
    return operator(features[:, :3], features[:, 3:], value.predict)


def tau_max_policy_targets(operator: BellmanOperator, features: np.ndarray, value: ValueApproximator) -> np.ndarray:
    """(T_{tau_max} V)(x) (N,): one backup of the policy that always waits tau_max(w_hat)."""
    upper = operator.bounds(features[:, 3:])[1]
    return operator.q_values(features[:, :3], features[:, 3:], upper[:, None], value.predict)[0][:, 0]


class _Backups:
    """Targets for a batch: one Bellman operator per sampling cost in it (one for a single-S network).

    Rows (N, 5) are backed up at the problem's S; rows (N, 6) at the S of their last column
    (a conditioned network), grouped by value (a batch holds ``cost_groups`` distinct costs).
    """

    def __init__(self, problem: ProblemConfig, tau_max, settings: BellmanSettings) -> None:
        self.problem, self.tau_max, self.settings = problem, tau_max, settings
        self._operators: dict[float, BellmanOperator] = {}

    def operator(self, sampling_cost: float) -> BellmanOperator:
        if sampling_cost not in self._operators:
            if len(self._operators) > 64:  # fresh costs every step: keep the cache bounded
                self._operators.clear()
            self._operators[sampling_cost] = BellmanOperator(
                problem=_with_sampling_cost(self.problem, sampling_cost), tau_max=self.tau_max, settings=self.settings)
        return self._operators[sampling_cost]

    def __call__(self, features: np.ndarray, value: ValueApproximator, *, evaluate_tau_max: bool = False,
                 policy_value: ValueApproximator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(targets (N,), tau / tau_max (N,) of the intervals backed up).

        Default: (M V)(x). ``evaluate_tau_max``: Q(x, tau_max; V). ``policy_value``: Q(x, tau; V)
        at the greedy intervals tau of ``policy_value`` (fitted policy evaluation).
        """
        def bound(approximator, cost):
            return approximator if features.shape[1] == 5 else approximator.with_sampling_cost(cost)

        if features.shape[1] == 5:
            groups = [(np.arange(features.shape[0]), self.problem.cost.sampling_cost)]
        else:
            groups = [(np.flatnonzero(features[:, 5] == cost), float(cost)) for cost in np.unique(features[:, 5])]
        targets = np.empty(features.shape[0])
        ratios = np.ones(features.shape[0])
        for rows, cost in groups:
            operator = self.operator(cost)
            states = features[rows, :5]
            if evaluate_tau_max:
                targets[rows] = tau_max_policy_targets(operator, states, bound(value, cost))
                continue
            backup = bellman_targets(operator, states, bound(value if policy_value is None else policy_value, cost))
            ratios[rows] = backup.tau_star / backup.tau_max
            if policy_value is None:
                targets[rows] = backup.value
            else:
                targets[rows] = operator.q_values(states[:, :3], states[:, 3:], backup.tau_star[:, None],
                                                  bound(value, cost).predict)[0][:, 0]
        return targets, ratios


def with_sampling_costs(rng: np.random.Generator, features: np.ndarray, trained_range: tuple[float, ...],
                        groups: int) -> np.ndarray:
    """Features (N, 5) -> (N, 6) with a sixth column S: ``groups`` log-uniform costs, in equal blocks."""
    if not trained_range:
        return features
    low, high = (math.log(v) for v in trained_range)
    costs = np.exp(rng.uniform(low, high, groups))
    return np.column_stack([features, costs[np.arange(features.shape[0]) * groups // features.shape[0]]])


def _interval_percentiles(probe: np.ndarray, ratios: np.ndarray) -> np.ndarray:
    """p10, p50, p90 of the greedy tau / tau_max on the probe set, flat (3 per sampling cost of a
    conditioned probe set, in increasing S: the decisions at every S must settle, and pooled
    percentiles of a mixture can sit still while one cost's decisions move)."""
    if probe.shape[1] == 5:
        return np.percentile(ratios, [10, 50, 90])
    return np.concatenate([np.percentile(ratios[probe[:, 5] == cost], [10, 50, 90]) for cost in np.unique(probe[:, 5])])


def _summarise_properties(records: list[dict]) -> dict:
    if not records:
        return {}
    keys = [k for k, v in records[0].items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return {k: {"median": float(np.median([r[k] for r in records])), "max": float(np.max([r[k] for r in records]))}
            for k in keys} | {"measurements": len(records)}


def train_value_function(
    *,
    problem: ProblemConfig,
    tau_max,
    config: TrainingConfig,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: Callable[[int, float, float], None] | None = None,
) -> TrainingResult:
    """Run approximate value iteration until the stopping rule holds or ``max_steps``.

    ``progress(step, change, loss)`` is called once per step (the CLI drives a tqdm bar).
    With ``checkpoint`` set, a resumable checkpoint is written every ``checkpoint_every``
    steps; ``resume=True`` continues from it (reproducibly, but Adam's moments restart, so
    not bit-identical to an uninterrupted run).
    """
    rng = np.random.default_rng(config.seed)
    operator = BellmanOperator(problem=problem, tau_max=tau_max, settings=config.bellman)
    approximator_config = dict(config.approximator)
    if config.sampling_cost_range:
        approximator_config["sampling_cost_range"] = list(config.sampling_cost_range)
    value = with_baseline(make_approximator(approximator_config, domain=problem.domain, rng=rng), config.baseline, operator)
    conditioned = isinstance(value, SamplingCostConditionedValue)
    backups = _Backups(problem, tau_max, config.bellman)
    probe = with_sampling_costs(rng, sample_states(rng, config.probe_states, problem, config),
                                config.sampling_cost_range, config.cost_groups)
    predict = value.predict_conditioned if isinstance(value, SamplingCostConditionedValue) else value.predict
    state = _TrainingState()
    if resume:
        if checkpoint is None or not checkpoint.exists():
            raise ModelFileError(f"cannot resume: no checkpoint at {checkpoint}")
        state = _load_training_state(checkpoint, value, rng, config)
    if config.method == "lspi":
        return _train_lspi(value, backups, probe, config, rng, state, checkpoint, progress)
    previous = predict(probe)
    policy: ValueApproximator | None = None  # the frozen copy whose greedy intervals are evaluated
    twin = (with_baseline(make_approximator(approximator_config, domain=problem.domain, rng=rng), config.baseline,
                          operator) if config.double_estimator else None)
    started = time.perf_counter() - state.elapsed
    change = math.inf
    while state.step < config.max_steps and state.below < config.patience:
        features = with_sampling_costs(rng, sample_states(rng, config.batch_size, problem, config),
                                       config.sampling_cost_range, config.cost_groups)
        evaluating = state.step < config.evaluation_steps
        improving_step = state.step - config.evaluation_steps
        if config.improve_every and not evaluating and (policy is None or improving_step % config.improve_every == 0):
            # Policy improvement: freeze the intervals the next improve_every targets are valued at.
            policy = value.clone()
        if twin is not None and not evaluating:
            targets = backups(features, twin, policy_value=value)[0]
        else:
            targets = backups(features, value, evaluate_tau_max=evaluating, policy_value=policy)[0]
        schedule_step = state.step - (0 if evaluating else config.evaluation_steps)
        if twin is not None:
            twin_features = with_sampling_costs(rng, sample_states(rng, config.batch_size, problem, config),
                                                config.sampling_cost_range, config.cost_groups)
            twin_targets = backups(twin_features, value if not evaluating else twin, evaluate_tau_max=evaluating,
                                   policy_value=None if evaluating else twin)[0]
            twin.set_step_scale(1.0 / (1.0 + schedule_step / config.step_decay))
            for _ in range(config.fits_per_step):
                twin.fit_step(twin_features, twin_targets)
        solving = evaluating and config.evaluation_fit == "least_squares"
        # The Desired Properties probe single-S networks (5 features) only.
        measure = not conditioned and not solving and (state.step + 1) % config.properties_every == 0
        value.set_step_scale(1.0 / (1.0 + schedule_step / config.step_decay))
        before = value.clone() if measure else None
        if solving:
            loss = float(np.mean((predict(features) - targets) ** 2))
            _fit_quadratic(value, features, targets)
        else:
            loss = value.fit_step(features, targets)
            for _ in range(config.fits_per_step - 1):
                value.fit_step(features, targets)
        if before is not None:
            state.properties.append(desired_properties(before, value, features[0], float(targets[0]),
                                                          domain=problem.domain, rng=rng))
        current = predict(probe)
        change = float(np.max(np.abs(current - previous)))
        previous = current
        if config.stopping == "value_change":
            state.below = state.below + 1 if change < config.epsilon and not evaluating else 0
        elif not evaluating and (schedule_step + 1) % config.check_every == 0:
            _check_greedy_intervals(state, probe, backups, value, config)
        state.step += 1
        state.history["change"].append(change)
        state.history["loss"].append(float(loss))
        if checkpoint is not None and state.step % config.checkpoint_every == 0:
            state.elapsed = time.perf_counter() - started
            _save_training_state(checkpoint, value, rng, config, state)
        if progress is not None:
            progress(state.step, change, float(loss))
    return _training_result(value, backups, probe, predict, config, state, time.perf_counter() - started, change)


def _check_greedy_intervals(state: "_TrainingState", probe: np.ndarray, backups: "_Backups", value,
                            config: TrainingConfig) -> None:
    """One check of the greedy_intervals rule after step ``state.step``: record the greedy
    tau / tau_max percentiles on the probe set and count the check as settled when none moved by
    ``interval_tolerance`` since the last one."""
    percentiles = _interval_percentiles(probe, backups(probe, value)[1])
    checks = state.history["intervals"]
    moved = np.max(np.abs(percentiles - np.asarray(checks[-1][1:]))) if checks else math.inf
    checks.append([state.step + 1, *(float(v) for v in percentiles)])
    state.below = state.below + 1 if moved < config.interval_tolerance else 0


def _training_result(value, backups: "_Backups", probe: np.ndarray, predict, config: TrainingConfig,
                     state: "_TrainingState", wall_time: float, change: float) -> TrainingResult:
    """The result of a run that ended: its Bellman residual and greedy intervals on the probe set."""
    residual_value, tau_ratio = backups(probe, value)
    gap = residual_value - predict(probe)
    return TrainingResult(
        approximator=value,
        converged=state.below >= config.patience,
        steps=state.step,
        wall_time=wall_time,
        final_change=change,
        bellman_residual={
            "sup": float(np.max(np.abs(gap))),
            "mean_abs": float(np.mean(np.abs(gap))),
            "relative_sup": float(np.max(np.abs(gap) / np.abs(residual_value))),
            "probe_states": int(probe.shape[0]),
            "tau_star_over_tau_max": {
                "median": float(np.median(tau_ratio)),
                "p10": float(np.percentile(tau_ratio, 10)),
                "p90": float(np.percentile(tau_ratio, 90)),
            },
        },
        desired_properties=_summarise_properties(state.properties),
        history=state.history,
    )


def _train_lspi(value: ValueApproximator, backups: "_Backups", probe: np.ndarray, config: TrainingConfig,
                rng: np.random.Generator, state: "_TrainingState", checkpoint: Path | None,
                progress: Callable[[int, float, float], None] | None) -> TrainingResult:
    """Least-squares policy iteration (TrainingConfig.method "lspi"): each step one policy
    evaluation by LSTD on a fresh batch, of the greedy policy of the current value (of periodic
    ``lspi_start_period`` at step 0)."""
    inner = getattr(value, "inner", value)
    if not (hasattr(inner, "basis") and hasattr(inner, "set_coefficients")):
        raise ConfigError(f"method lspi needs an approximator linear in its coefficients (kind polynomial), "
                          f"not {inner.kind!r}")
    operator = backups.operator(backups.problem.cost.sampling_cost)
    started = time.perf_counter() - state.elapsed
    previous = value.predict(probe)
    change = math.inf
    while state.step < config.max_steps and state.below < config.patience:
        features = sample_states(rng, config.batch_size, backups.problem, config)
        taus = (_start_intervals(operator, features, config) if state.step == 0
                else bellman_targets(operator, features, value).tau_star)
        theta, loss = lstd(operator, inner, features, taus, floor=_baseline_of(value, features))
        inner.set_coefficients(theta)
        current = value.predict(probe)
        change = float(np.max(np.abs(current - previous)))
        previous = current
        _check_greedy_intervals(state, probe, backups, value, config)
        state.step += 1
        state.history["change"].append(change)
        state.history["loss"].append(loss)
        if checkpoint is not None:
            state.elapsed = time.perf_counter() - started
            _save_training_state(checkpoint, value, rng, config, state)
        if progress is not None:
            progress(state.step, change, loss)
    return _training_result(value, backups, probe, value.predict, config, state, time.perf_counter() - started, change)


def _start_intervals(operator: BellmanOperator, features: np.ndarray, config: TrainingConfig) -> np.ndarray:
    """The intervals (N,) [s] of LSPI's first policy: periodic ``lspi_start_period`` within the bounds."""
    lower, upper = operator.bounds(features[:, 3:])
    return np.clip(config.lspi_start_period if config.lspi_start_period > 0 else math.inf, lower, upper)


def _baseline_of(value: ValueApproximator, features: np.ndarray) -> np.ndarray:
    """The baseline (N,) of a value at ``features``: V_lb(w_hat) under LowerBoundedValue, else 0."""
    return value._floor(features) if isinstance(value, LowerBoundedValue) else np.zeros(features.shape[0])


def lstd(operator: BellmanOperator, approximator, features: np.ndarray, taus: np.ndarray,
         floor: np.ndarray | float = 0.0) -> tuple[np.ndarray, float]:
    """Coefficients of the value of the policy that waits ``taus`` (N,) [s] at ``features`` (N, 5),
    on the linear basis of ``approximator`` (its ``basis``), and the mean squared residual of its
    evaluation equation on the batch.

    V = floor + basis' theta, with ``floor`` (N,) or a scalar a baseline that depends on w_hat
    only (V_lb: the same at a state and at its successors), solves floor + basis(x)' theta =
    c + d (floor + psi' theta) (BellmanOperator.policy_evaluation_terms) in the least-squares
    sense of LSTD: Phi' (Phi - d Psi) theta = Phi' (c - (1 - d) floor).
    """
    phi = approximator.basis(features)
    cost, discount, psi = operator.policy_evaluation_terms(features[:, :3], features[:, 3:], taus, approximator.basis)
    target = cost - (1.0 - discount) * floor
    difference = phi - discount[:, None] * psi
    theta = np.linalg.lstsq(phi.T @ difference, phi.T @ target, rcond=None)[0]
    return theta, float(np.mean((difference @ theta - target) ** 2))


@dataclass
class _TrainingState:
    """Where a run stands; a resumable checkpoint saves it."""

    step: int = 0
    below: int = 0  # consecutive checks inside the stopping rule's tolerance
    elapsed: float = 0.0  # wall seconds of the run so far, over resumptions
    history: dict[str, list] = field(default_factory=lambda: {"change": [], "loss": [], "intervals": []})
    properties: list[dict] = field(default_factory=list)  # Desired Properties measurements


def _fit_quadratic(value: ValueApproximator, features: np.ndarray, targets: np.ndarray) -> float:
    """The least-squares solve of a value with a quadratic part (evaluation_fit least_squares)."""
    solve = getattr(value, "fit_quadratic", None)
    if solve is None:
        raise ConfigError(f"evaluation_fit least_squares needs an approximator with a quadratic part "
                          f"(kind quadratic_residual), not {value.kind!r}")
    return solve(features, targets)


def _save_training_state(path: Path, value: ValueApproximator, rng: np.random.Generator, config: TrainingConfig,
                         state: _TrainingState) -> None:
    payload = {
        "kind": "selftrig-training-state",
        "config": jsonable(config.to_dict()),
        "approximator": value.state_dict(),
        "rng": jsonable(rng.bit_generator.state),
        "step": state.step,
        "below": state.below,
        "elapsed": state.elapsed,
        "history": state.history,
        "properties": [jsonable(p) for p in state.properties],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def _load_training_state(path: Path, value: ValueApproximator, rng: np.random.Generator,
                         config: TrainingConfig) -> _TrainingState:
    try:
        payload = torch.load(path, weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files; report them as one
        raise ModelFileError(f"cannot read training checkpoint {path}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("kind") != "selftrig-training-state":
        raise ModelFileError(f"{path} is not a selftrig training checkpoint")
    if payload["config"] != jsonable(config.to_dict()):
        raise ModelFileError(f"{path} was written with a different training configuration; start afresh or pass the same arguments")
    value.load_state_dict(payload["approximator"])
    rng.bit_generator.state = payload["rng"]
    return _TrainingState(**{f.name: payload[f.name] for f in dataclasses.fields(_TrainingState)})


def jsonable(value: Any) -> Any:
    """Plain Python containers and scalars only (weights_only-loadable, JSON-comparable)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def expected_card(problem: ProblemConfig, tau_max) -> dict:
    """What a value-network card must match to be used with this problem and tau_max."""
    return {"problem": jsonable(problem.to_dict()), "tau_max": jsonable(tau_max.describe())}


def model_card(*, problem: ProblemConfig, tau_max, config: TrainingConfig, result: TrainingResult) -> dict:
    """The JSON model card written beside a trained value network."""
    return expected_card(problem, tau_max) | {
        "value_baseline": config.baseline,
        "domain": jsonable(dataclasses.asdict(problem.domain)),
        "training": jsonable(config.to_dict()),
        "seed": config.seed,
        "converged": result.converged,
        "steps": result.steps,
        "final_change": result.final_change,
        "bellman_residual": jsonable(result.bellman_residual),
        "desired_properties": jsonable(result.desired_properties),
        "wall_time_s": result.wall_time,
        "torch_version": torch.__version__,
    }
