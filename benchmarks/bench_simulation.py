"""Episodes per second of core.evaluation.simulation.simulate_episode per policy (12 s case study, default filter).

Usage: .venv/bin/python benchmarks/bench_simulation.py [--episodes N] [--tau-max SPEC] [--out FILE]
Writes JSON (default build/bench_simulation.json). Target: one tau_max episode well under 0.5 s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.policies import make_policy
from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode
from selftrig_ros.core.stability.taumax import make_tau_max

TARGET_TAU_MAX_EPISODE_S = 0.5


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--tau-max", default="lmi")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "build" / "bench_simulation.json")
    args = parser.parse_args(argv)
    problem = ProblemConfig()
    tau_max = make_tau_max(args.tau_max, problem)
    config = EpisodeConfig()
    policies = {
        "tau_max": make_policy("tau_max", problem=problem, tau_max=tau_max),
        "periodic_0.1": make_policy("periodic", problem=problem, tau_max=tau_max, period=0.1),
        "periodic_0.3": make_policy("periodic", problem=problem, tau_max=tau_max, period=0.3),
        "event": make_policy("event", problem=problem, tau_max=tau_max),
    }
    results = {}
    for name, policy in policies.items():
        seconds, attempts = [], []
        for episode in range(args.episodes):
            started = time.perf_counter()
            result = simulate_episode(problem=problem, policy=policy, config=config, seed=(0, episode))
            seconds.append(time.perf_counter() - started)
            attempts.append(result.attempt_times.size)
        results[name] = {
            "median_episode_s": statistics.median(seconds),
            "max_episode_s": max(seconds),
            "episodes_per_second": len(seconds) / sum(seconds),
            "mean_transmission_attempts": float(np.mean(attempts)),
            "median_ms_per_transmission": 1e3 * statistics.median(s / a for s, a in zip(seconds, attempts)),
        }
        print(f"{name:14s} {results[name]['episodes_per_second']:6.1f} episodes/s, "
              f"median {1e3 * results[name]['median_episode_s']:.1f} ms/episode")
    document = {
        "benchmark": "simulate_episode, 12 s case study, 1000 particles",
        "episodes": args.episodes,
        "tau_max": tau_max.describe().get("name"),
        "policies": results,
        "target_tau_max_episode_s": TARGET_TAU_MAX_EPISODE_S,
        "meets_target": results["tau_max"]["median_episode_s"] < TARGET_TAU_MAX_EPISODE_S,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "load_average_1min": os.getloadavg()[0],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    print(f"wrote {args.out}")
    return document


if __name__ == "__main__":
    main()
