"""Where the adp policy loses to periodic in the case study: the reference switches.

Not product code: the analysis behind README's "ADP against periodic in the tradeoff case study",
on core APIs only, so that its numbers can be re-run. For each policy, over ``--episodes``
episodes of the case study (core.evaluation.simulation, the particle filter in the loop, common random
numbers), per schedule segment:

* the discounted state cost, the integral of gamma^t x'Qx over the segment (the part of J a
  triggering policy moves; the input cost is close to the feed-forward floor for every policy);
* tau / tau_max at the decisions taken in the segment (p10 / p50 / p90);

and per switch of the schedule:

* the delay from the switch to the first transmission after it (the robot holds the previous
  segment's input until then, while the reference already runs the new one);
* the largest |(x1, x2)| in the second after the switch.

The policy's model assumes a reference that stays within the e_w box of the transmitted one
between two transmissions; a switch of the schedule breaks that, and a policy that chose a long
interval just before it keeps steering with the old input for most of that interval.

    python scripts/case_study_switches.py --config tradeoff --episodes 100
"""

from __future__ import annotations

import argparse

import numpy as np

from selftrig_ros.core.models import limit_torch_threads, load_value_network
from selftrig_ros.core.policies import make_policy
from selftrig_ros.core.problem import build_tau_max, load_problem
from selftrig_ros.core.dynamics.reference import ReferenceSchedule
from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode


def segment_report(problem, policy, config: EpisodeConfig, episodes: int) -> dict:
    """Per-segment state cost and intervals, per-switch delay and peak error, averaged over episodes."""
    starts = np.asarray(config.schedule.starts)
    edges = np.append(starts, config.horizon)
    weights = np.asarray(problem.cost.q)
    state_cost = np.zeros((episodes, starts.size))
    ratios: list[list[float]] = [[] for _ in starts]
    total = np.zeros(episodes)
    delays = np.zeros((episodes, starts.size - 1))
    peaks = np.zeros((episodes, starts.size - 1))
    for episode in range(episodes):
        result = simulate_episode(problem=problem, policy=policy, config=config, seed=(0, episode))
        total[episode] = result.cost.discounted_cost
        step = result.times[1] - result.times[0]
        stage = np.exp(problem.cost.log_gamma * result.times) * ((result.errors ** 2) @ weights) * step
        decided = result.attempt_times[~result.lost]
        for index in range(starts.size):
            inside = (result.times >= edges[index]) & (result.times < edges[index + 1])
            state_cost[episode, index] = stage[inside].sum()
            at = (result.attempt_times >= edges[index]) & (result.attempt_times < edges[index + 1])
            ratios[index] += list(result.taus[at] / result.tau_maxes[at])
        for index, switch in enumerate(starts[1:]):
            delays[episode, index] = decided[decided >= switch].min(initial=config.horizon) - switch
            after = (result.times >= switch) & (result.times < switch + 1.0)
            peaks[episode, index] = np.linalg.norm(result.errors[after, :2], axis=1).max()
    return {"J": total, "state_cost": state_cost.mean(axis=0),
            "state_cost_ci95": 1.96 * state_cost.std(axis=0, ddof=1) / np.sqrt(episodes),
            "tau_ratio_percentiles": [np.percentile(r, [10, 50, 90]) for r in ratios],
            "switch_delay": delays.mean(axis=0), "switch_peak_error": peaks.mean(axis=0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tradeoff", help="problem preset or YAML (default tradeoff)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--periods", default="0.4", help="periodic baselines [s], comma-separated (default 0.4)")
    parser.add_argument("--switch-times", default=None,
                        help="the schedule's two switch times [s], e.g. 1.83,8.9 (default: the case study's 1.83,8.8)")
    args = parser.parse_args()
    limit_torch_threads()
    problem = load_problem(args.config, [])
    tau_max = build_tau_max(problem)
    value, _card = load_value_network(None, problem, tau_max)
    policies = {"adp": make_policy("adp", problem=problem, tau_max=tau_max, value_fn=value.predict)}
    for period in (float(text) for text in args.periods.split(",")):
        policies[f"periodic_{period:g}"] = make_policy("periodic", problem=problem, tau_max=tau_max, period=period)
    config = EpisodeConfig()
    if args.switch_times is not None:
        switches = tuple(float(text) for text in args.switch_times.split(","))
        config = EpisodeConfig(schedule=ReferenceSchedule(starts=(0.0, *switches), velocities=config.schedule.velocities))
    starts = config.schedule.starts
    segments = [f"({v:g}, {w:g}) from {start:g} s" for start, (v, w) in zip(starts, config.schedule.velocities)]
    print(f"{args.episodes} episodes, problem {args.config}, segments: {'; '.join(segments)}")
    first = None
    for name, policy in policies.items():
        report = segment_report(problem, policy, config, args.episodes)
        first = report["J"] if first is None else first
        difference = report["J"] - first
        print(f"{name}: J {report['J'].mean():.4f}, minus adp's {difference.mean():+.4f} +- "
              f"{1.96 * difference.std(ddof=1) / np.sqrt(args.episodes):.4f} (paired)")
        for index, label in enumerate(segments):
            p10, p50, p90 = report["tau_ratio_percentiles"][index]
            print(f"  segment {label}: state cost {report['state_cost'][index]:.4f} +- "
                  f"{report['state_cost_ci95'][index]:.4f}, tau/tau_max p10/50/90 {p10:.2f}/{p50:.2f}/{p90:.2f}")
        for index, switch in enumerate(starts[1:]):
            print(f"  switch at {switch:g} s: first transmission after it {report['switch_delay'][index]:.3f} s "
                  f"later, peak |(x1, x2)| in the next second {report['switch_peak_error'][index]:.3f} m")


if __name__ == "__main__":
    main()
