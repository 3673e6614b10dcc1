"""Monte-Carlo evaluation of triggering policies on the case study, with common random numbers.

Every policy runs the same episodes: episode k uses the seed ``(seed, k)`` for every policy, so all
policies see the same reference disturbance, sensor noise, losses and initial error
(core.evaluation.simulation). Per policy and metric the report gives the mean over episodes with a 95%
Student-t confidence interval; for every pair of policies it gives the paired difference per
episode with its own interval. Common random numbers make the paired intervals much narrower
than the difference of two independent intervals.

Variants
--------
``initial="case"``
    x(0) from the episode config (the case-study default, core.evaluation.simulation.CASE_STUDY_INITIAL_ERROR).
``initial="random"``
    x(0) ~ U([-2, 2] m x [-2, 2] m x [-pi/2, pi/2] rad) (:data:`RANDOM_INITIAL_ERROR_BOX`), drawn
    per episode from its own stream (the same x(0) for every policy).
``long_horizon=True``
    horizon max(T, 60 s) (:data:`LONG_HORIZON`). The schedule's last segment holds for ever
    (ReferenceSchedule), so the case study continues at (2, 2) after 8.8 s. The 12 s cost is far
    from the infinite-horizon cost (gamma^12 = 0.61 of the discount weight lies beyond 12 s);
    at 60 s gamma^60 = 0.086 remains.

Tail estimate
-------------
The cost beyond T is estimated from the last ``tail_window`` seconds (by default the part of the
schedule's last segment inside the episode, at most :data:`MAX_TAIL_WINDOW`: a window reaching
into an earlier segment would extrapolate that segment's rate); if the (stationary) last
segment costs J_W over a window of "discount length" n_W (seconds in the SMDP form, transmissions
in the per-transmission form), a stationary continuation costs

    tail = g^{n_T} J_W / (1 - g^{n_W})

from T on (g = gamma, n_T the discount length of the whole episode); J_W is core.evaluation.realized_cost
of the window. It is an estimate (stationarity of the last segment), not a bound; the report
gives ``tail_estimate`` and ``infinite_horizon_estimate`` = J + tail with their intervals.
In the 12 s case study the window is only [8.8, 12] s: it holds about ten transmissions (the
rate is quantised) and starts before a policy has noticed the switch (the first transmission
after 8.8 s comes up to one slow-segment tau_max later), so its tail (~60% of the total) is
indicative only; measured with the LMI bound, tau_max's J + tail is ~760 at 12 s against ~880 at
60 s. With ``long_horizon`` the tail is ~8% of the total and a 10% error in it moves the total
by < 1%: use the long horizon for infinite-horizon comparisons.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from scipy import stats

from selftrig_ros.core.config import CostParams, ProblemConfig
from selftrig_ros.core.errors import ConfigError, ConfigTypeError
from selftrig_ros.core.policies import PeriodicPolicy, Policy
from selftrig_ros.core.evaluation.realized_cost import realized_cost
from selftrig_ros.core.evaluation.simulation import EpisodeConfig, EpisodeResult, simulate_episode

RANDOM_INITIAL_ERROR_BOX = (2.0, 2.0, math.pi / 2)
LONG_HORIZON = 60.0
MAX_TAIL_WINDOW = 10.0
INITIAL_MODES = ("case", "random")
CONFIDENCE = 0.95

#: Per-episode metrics (name -> description) in report order.
METRICS = {
    "discounted_cost": "J: discounted tracking + sampling cost over [0, T]",
    "tracking_cost": "discounted integral of x'Qx + u'Ru",
    "feedforward_cost": "the part of tracking_cost no sampling policy can change: the discounted integral of "
                        "w_r' R w_r, the input cost of following the nominal reference at zero error",
    "sampling_cost": "discounted sum of S over received transmissions",
    "transmissions": "received transmissions",
    "transmission_rate": "received transmissions per second",
    "lost_transmissions": "transmissions lost by the link",
    "mean_tau_ratio": "mean tau / tau_max over the decisions",
    "max_error": "max ||x(t)|| over the samples (x3 in rad counted like metres)",
    "tail_estimate": "estimated discounted cost after T (stationary last window)",
    "infinite_horizon_estimate": "J + tail_estimate",
}
#: Metrics whose paired differences the report lists.
PAIRED_METRICS = ("discounted_cost", "tracking_cost", "transmissions", "infinite_horizon_estimate")


@dataclass(frozen=True)
class Summary:
    """Mean of ``n`` finite samples with a Student-t confidence interval.

    half_width : t_{(1+CONFIDENCE)/2, n-1} * std / sqrt(n) (NaN for n < 2); low/high = mean -/+ it.
    """

    mean: float
    std: float
    half_width: float
    n: int

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width

    def to_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "std": self.std, "ci95_half_width": self.half_width, "ci95_low": self.low,
                "ci95_high": self.high, "n": self.n}


def summarise(samples) -> Summary:
    """Mean, sample standard deviation and 95% Student-t half width of the finite entries of ``samples``."""
    values = np.asarray(samples, dtype=np.float64).reshape(-1)
    values = values[np.isfinite(values)]
    n = int(values.size)
    if n == 0:
        return Summary(mean=math.nan, std=math.nan, half_width=math.nan, n=0)
    if n == 1:
        return Summary(mean=float(values[0]), std=math.nan, half_width=math.nan, n=1)
    std = float(values.std(ddof=1))
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1)) * std / math.sqrt(n)
    return Summary(mean=float(values.mean()), std=std, half_width=half, n=n)


def tail_estimate(result: EpisodeResult, cost: CostParams, window: float) -> float:
    """Estimated discounted cost after the episode end from its last ``window`` seconds (module docstring).

    Returns NaN when the window holds no transmission in the per-transmission form (no rate).
    """
    step = result.times[1] - result.times[0]
    samples = min(int(round(window / step)), result.times.size - 1)
    if samples < 1:
        raise ConfigError(f"tail_window {window!r} is shorter than the sample period {step!r}")
    start = result.times.size - 1 - samples
    t0, t_end = result.times[start], result.times[-1]
    received = result.transmission_times
    inside = received[received >= t0]
    window_cost = realized_cost(result.times[start:], result.errors[start:], result.inputs[start:], inside, cost)
    if cost.discounting == "smdp":
        total_length, window_length = t_end - result.times[0], t_end - t0
    else:
        total_length, window_length = received.size, inside.size
    if window_length == 0:
        return math.nan
    return float(math.exp(cost.log_gamma * total_length) * window_cost.discounted_cost
                 / -math.expm1(cost.log_gamma * window_length))


def default_tail_window(config: EpisodeConfig) -> float:
    """The schedule's last segment inside [0, T], at most :data:`MAX_TAIL_WINDOW` seconds [s]."""
    last_start = max(start for start in config.schedule.starts if start < config.horizon)
    return float(min(MAX_TAIL_WINDOW, config.horizon - last_start))


def feedforward_cost(config: EpisodeConfig, cost: CostParams) -> float:
    """Discounted integral over [0, T] of w_r(t)' R w_r(t) for the nominal schedule (trapezoid on the cost samples).

    u = control_law(x, w) equals the reference velocities at x = 0, so this input cost is paid by
    every policy that tracks the reference; the cost a triggering policy can change is the rest.
    (With the paper's discounting per transmission it is counted undiscounted, as the running
    cost of eq. (5) is.)
    """
    times = np.linspace(0.0, config.horizon, config.sample_count)
    rate = (config.schedule.nominal(times) ** 2) @ np.asarray(cost.r)
    if cost.discounting == "smdp":
        rate = rate * np.exp(cost.log_gamma * times)
    return float(np.trapezoid(rate, times))


def episode_metrics(result: EpisodeResult, cost: CostParams, tail_window: float,
                    feedforward: float = math.nan) -> dict[str, float]:
    """The :data:`METRICS` of one episode (``feedforward``: :func:`feedforward_cost` of its config)."""
    tail = tail_estimate(result, cost, tail_window)
    return {
        "discounted_cost": result.cost.discounted_cost,
        "tracking_cost": result.cost.tracking_cost,
        "feedforward_cost": feedforward,
        "sampling_cost": result.cost.sampling_cost,
        "transmissions": float(result.cost.transmissions),
        "transmission_rate": result.cost.transmission_rate,
        "lost_transmissions": float(result.lost.sum()),
        "mean_tau_ratio": result.mean_tau_ratio,
        "max_error": result.cost.max_error_norm,
        "tail_estimate": tail,
        "infinite_horizon_estimate": result.cost.discounted_cost + tail,
    }


@dataclass(frozen=True)
class EvaluationReport:
    """Per-episode metrics of every policy on common random numbers, and their summaries.

    metrics : policy name -> metric name -> (episodes,) samples (episode k at seed (seed, k)).
    wall_time : policy name -> seconds spent simulating its episodes.
    periodic : names of the periodic policies (candidates for the matched comparison).
    """

    problem: ProblemConfig
    config: EpisodeConfig
    episodes: int
    seed: int
    initial: str
    long_horizon: bool
    tail_window: float
    metrics: Mapping[str, Mapping[str, np.ndarray]]
    wall_time: Mapping[str, float]
    periodic: tuple[str, ...]

    @property
    def policies(self) -> tuple[str, ...]:
        return tuple(self.metrics)

    def summary(self, policy: str, metric: str) -> Summary:
        return summarise(self.metrics[policy][metric])

    def paired_difference(self, first: str, second: str, metric: str) -> Summary:
        """Summary of metric(first) - metric(second), episode by episode."""
        return summarise(np.asarray(self.metrics[first][metric]) - np.asarray(self.metrics[second][metric]))

    def episodes_per_second(self, policy: str) -> float:
        seconds = self.wall_time[policy]
        return self.episodes / seconds if seconds > 0 else math.inf

    def matched_periodic(self, reference: str = "adp") -> str | None:
        """The periodic policy with the fewest mean transmissions that still transmits no less than ``reference``.

        None when ``reference`` was not evaluated or every periodic policy transmits less.
        """
        if reference not in self.metrics:
            return None
        needed = self.summary(reference, "transmissions").mean
        candidates = [(self.summary(name, "transmissions").mean, name) for name in self.periodic
                      if self.summary(name, "transmissions").mean >= needed]
        return min(candidates)[1] if candidates else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able report (NaN and infinity become None)."""
        names = self.policies
        matched = self.matched_periodic()
        report = {
            "episodes": self.episodes,
            "seed": self.seed,
            "initial": self.initial,
            "long_horizon": self.long_horizon,
            "tail_window_s": self.tail_window,
            "confidence": CONFIDENCE,
            "problem": self.problem.to_dict(),
            "episode_config": self.config.to_dict(),
            "metric_descriptions": dict(METRICS),
            "policies": {
                name: {
                    "summary": {metric: self.summary(name, metric).to_dict() for metric in METRICS},
                    "wall_time_s": self.wall_time[name],
                    "episodes_per_second": self.episodes_per_second(name),
                    "episodes": {metric: np.asarray(values).tolist() for metric, values in self.metrics[name].items()},
                }
                for name in names
            },
            "paired_differences": [
                {"first": first, "second": second,
                 **{metric: self.paired_difference(first, second, metric).to_dict() for metric in PAIRED_METRICS}}
                for i, first in enumerate(names) for second in names[i + 1:]
            ],
            "matched_periodic": None if matched is None else {
                "reference": "adp", "periodic": matched,
                "discounted_cost_difference": self.paired_difference("adp", matched, "discounted_cost").to_dict(),
                "transmissions_difference": self.paired_difference("adp", matched, "transmissions").to_dict(),
            },
        }
        return _json_safe(report)

    def format_table(self) -> str:
        """Fixed-width text table: one row per policy, then paired J differences against the first policy."""
        columns = (("J", "discounted_cost", 1), ("tracking", "tracking_cost", 2), ("transmissions", "transmissions", 1),
                   ("tx/s", "transmission_rate", 2), ("tau/tau_max", "mean_tau_ratio", 3), ("max|x|", "max_error", 2),
                   ("J+tail", "infinite_horizon_estimate", 1))
        cells = [["policy", *(title for title, _, _ in columns), "ep/s"]]
        for name in self.policies:
            row = [name]
            for _, metric, digits in columns:
                row.append(_format_summary(self.summary(name, metric), digits))
            row.append(f"{self.episodes_per_second(name):.1f}")
            cells.append(row)
        widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
        schedule = self.config.schedule
        reference = ", ".join(f"({v:g}, {w:g}) from {start:g} s" for start, (v, w) in zip(schedule.starts, schedule.velocities))
        lines = [f"{self.episodes} episodes, T = {self.config.horizon:g} s, initial = {self.initial}, "
                 f"seed = {self.seed}, tail window = {self.tail_window:g} s; mean ± 95% CI half width (Student t)",
                 f"reference: {reference}" + ("; a transmission at every switch (transmit_at_reference_changes)"
                                              if self.config.transmit_at_reference_changes else "")]
        floor = self.summary(self.policies[0], "feedforward_cost").mean
        if math.isfinite(floor):
            lines.append(f"feed-forward input cost (in every J and tracking, no policy can change it): {floor:.4g}")
        lines += ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in cells]
        names = self.policies
        if len(names) > 1:
            lines.append(f"paired J difference (policy - {names[0]}), common random numbers:")
            for name in names[1:]:
                lines.append(f"  {name}: {_format_summary(self.paired_difference(name, names[0], 'discounted_cost'), 1)}")
        matched = self.matched_periodic()
        if matched is not None:
            difference = self.paired_difference("adp", matched, "discounted_cost")
            lines.append(f"adp vs {matched} (fewest transmissions >= adp's): J difference "
                         f"{_format_summary(difference, 1)}")
        return "\n".join(lines)


def _format_summary(summary: Summary, digits: int) -> str:
    """``mean ± half width`` with at least ``digits`` decimals, more when the half width needs them
    (two significant digits of the CI), so a J of 2.1 ± 0.03 is not printed as 2.1 ± 0.0."""
    if not math.isfinite(summary.mean):
        return "n/a"
    if not math.isfinite(summary.half_width):
        return f"{summary.mean:.{digits}f}"
    if summary.half_width > 0:
        digits = max(digits, min(4, 1 - math.floor(math.log10(summary.half_width))))
    return f"{summary.mean:.{digits}f} ± {summary.half_width:.{digits}f}"


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(key): _json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def evaluate(
    *,
    problem: ProblemConfig,
    policies: Mapping[str, Policy],
    config: EpisodeConfig,
    episodes: int,
    seed: int,
    progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
    initial: str = "case",
    long_horizon: bool = False,
    tail_window: float | None = None,
) -> EvaluationReport:
    """Run ``episodes`` episodes of every policy on common random numbers.

    Parameters
    ----------
    problem : control problem.
    policies : name -> policy, in report order.
    config : episode settings (its horizon and initial error are overridden by the variants).
    episodes : number of episodes per policy (>= 1; confidence intervals need >= 2).
    seed : base seed >= 0; episode k runs at seed (seed, k) for every policy.
    progress : wraps the loop over episode indices (the CLI passes a tqdm bar); None: no progress.
    initial : "case" (config's initial error) or "random" (:data:`RANDOM_INITIAL_ERROR_BOX`).
    long_horizon : run max(T, :data:`LONG_HORIZON`) seconds.
    tail_window : seconds at the end of each episode used for the tail estimate (> 0); None:
        :func:`default_tail_window`.

    Returns
    -------
    EvaluationReport
    """
    if not isinstance(policies, Mapping) or not policies:
        raise ConfigError("policies must be a non-empty mapping name -> policy")
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ConfigError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    if initial not in INITIAL_MODES:
        raise ConfigError(f"initial must be one of {', '.join(INITIAL_MODES)}, got {initial!r}")
    if not isinstance(config, EpisodeConfig):
        raise ConfigTypeError(f"config must be an EpisodeConfig, got {type(config).__name__}")
    if tail_window is not None and not (isinstance(tail_window, (int, float)) and math.isfinite(tail_window)
                                        and tail_window > 0):
        raise ConfigError(f"tail_window must be a finite number > 0, got {tail_window!r}")
    if initial == "random":
        config = dataclasses.replace(config, initial_error=None, initial_error_box=RANDOM_INITIAL_ERROR_BOX)
    if long_horizon:
        config = dataclasses.replace(config, horizon=max(config.horizon, LONG_HORIZON))
    if tail_window is None:
        tail_window = default_tail_window(config)
    names = list(policies)
    floor = feedforward_cost(config, problem.cost)
    samples: dict[str, dict[str, list[float]]] = {name: {metric: [] for metric in METRICS} for name in names}
    wall_time = dict.fromkeys(names, 0.0)
    indices: Iterable[int] = range(int(episodes))
    for episode in (indices if progress is None else progress(indices)):
        for name in names:
            started = time.perf_counter()
            result = simulate_episode(problem=problem, policy=policies[name], config=config, seed=(int(seed), episode))
            wall_time[name] += time.perf_counter() - started
            for metric, value in episode_metrics(result, problem.cost, tail_window, floor).items():
                samples[name][metric].append(value)
    metrics = {name: {metric: np.asarray(values) for metric, values in per_policy.items()}
               for name, per_policy in samples.items()}
    return EvaluationReport(
        problem=problem, config=config, episodes=int(episodes), seed=int(seed), initial=initial,
        long_horizon=bool(long_horizon), tail_window=float(tail_window), metrics=metrics, wall_time=wall_time,
        periodic=tuple(name for name in names if isinstance(policies[name], PeriodicPolicy)),
    )
