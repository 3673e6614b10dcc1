"""Latency of one trigger decision: core.policies.AdpPolicy.decide for one state, one thread.

The value network is ``--model`` (default models/value_net.pt for the paper problem; a missing
default falls back to a freshly initialised MLP from ``make_approximator({"kind": "mlp"}, ...)``,
the same architecture and cost, other values), checked against ``--problem`` with
``--sampling-cost``: with the shipped cost bank (``--model models/value_net_tradeoff_s.pt
--problem tradeoff --sampling-cost 3``) an S between two members evaluates both (two networks: the slowest
decision the bank has). ``--runs N`` repeats the measurement N times in a row (the target must
hold in each). ``torch.set_num_threads(1)`` as in the ROS nodes. Every decision is
at a different state (x uniform on [-1, 1]^2 x [-pi, pi], w_hat uniform on the Domain box) and
is timed alone with perf_counter_ns after a warm-up. OpenBLAS runs one thread, as in the nodes. Target: p99 <= 1 ms.

    .venv/bin/python benchmarks/bench_decision.py [--decisions 5000] [--runs 5] [--profile] [--out FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as in the nodes (selftrig_ros.nodes); before numpy loads

import numpy as np
import torch

from selftrig_ros.core.dp.approximators import make_approximator
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.paths import VALUE_NET_FILE, default_models_dir
from selftrig_ros.core.policies import AdpPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem

from bench_bellman import sample_states

TARGET_P99_MS = 1.0
WARMUP = 50


def value_network(problem: ProblemConfig, tau_max, model: Path | None):
    """(approximator, description): ``model`` (default models/value_net.pt; a seeded fresh MLP
    when that default is missing), checked against ``problem`` and ``tau_max``."""
    path = model if model is not None else default_models_dir() / VALUE_NET_FILE
    if model is not None or path.exists():
        from selftrig_ros.core.models import load_value_network

        network, _ = load_value_network(path, problem, tau_max)
        return network, f"trained network {path.name}, S = {problem.cost.sampling_cost:g}"
    network = make_approximator({"kind": "mlp"}, domain=problem.domain, rng=np.random.default_rng(1))
    return network, f"freshly initialised MLP ({VALUE_NET_FILE} missing)"


def profile_top(policy: AdpPolicy, x: np.ndarray, w_hat: np.ndarray, top: int = 12) -> list[dict]:
    """cProfile of ``len(x)`` decisions: the ``top`` functions by own (tottime) cost, per decision."""
    profiler = cProfile.Profile()
    profiler.enable()
    for xi, wi in zip(x, w_hat):
        policy.decide(xi, wi)
    profiler.disable()
    stats = pstats.Stats(profiler, stream=io.StringIO())
    rows = []
    for (filename, line, name), (_, calls, own, cumulative, _) in stats.stats.items():
        rows.append({"function": f"{Path(filename).name}:{line}({name})", "calls_per_decision": calls / len(x),
                     "own_us_per_decision": 1e6 * own / len(x), "cumulative_us_per_decision": 1e6 * cumulative / len(x)})
    return sorted(rows, key=lambda row: row["own_us_per_decision"], reverse=True)[:top]


def run(decisions: int, seed: int, profile: bool, problem: ProblemConfig, model: Path | None = None) -> dict:
    torch.set_num_threads(1)
    tau_max = build_tau_max(problem)
    network, network_name = value_network(problem, tau_max, model)
    policy = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=network.predict)
    x, w_hat = sample_states(problem, decisions + WARMUP, seed)
    for xi, wi in zip(x[:WARMUP], w_hat[:WARMUP]):
        policy.decide(xi, wi)
    durations_ns = np.empty(decisions, dtype=np.int64)
    for k, (xi, wi) in enumerate(zip(x[WARMUP:], w_hat[WARMUP:])):
        start = time.perf_counter_ns()
        policy.decide(xi, wi)
        durations_ns[k] = time.perf_counter_ns() - start
    ms = durations_ns / 1e6
    p99 = float(np.percentile(ms, 99))
    result = {
        "benchmark": "AdpPolicy.decide, one state, torch.set_num_threads(1)",
        "value_function": network_name,
        "tau_max": problem.tau_max.text(),
        "decisions": decisions,
        "p50_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": p99,
        "max_ms": float(ms.max()),
        "min_ms": float(ms.min()),
        "target_p99_ms": TARGET_P99_MS,
        "meets_target": bool(p99 <= TARGET_P99_MS),
    }
    if profile or not result["meets_target"]:
        result["profile_top_own_time"] = profile_top(policy, x[WARMUP:WARMUP + 500], w_hat[WARMUP:WARMUP + 500])
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=5000, help="timed decisions (>= 2000 for the p99)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--profile", action="store_true", help="profile even when the target is met")
    parser.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    parser.add_argument("--model", type=Path, default=None, help="value network (default models/value_net.pt)")
    parser.add_argument("--problem", default="paper", help="problem preset or YAML file the network is checked against")
    parser.add_argument("--sampling-cost", type=float, default=None, help="S (default: the problem's)")
    parser.add_argument("--runs", type=int, default=1, help="measurements in a row; the target must hold in each")
    args = parser.parse_args(argv)
    if args.decisions < 1 or args.runs < 1:
        parser.error(f"--decisions and --runs must be >= 1, got {args.decisions} and {args.runs}")
    overrides = [] if args.sampling_cost is None else [f"cost.sampling_cost={args.sampling_cost!r}"]
    problem = load_problem(args.problem, overrides)
    runs = []
    for index in range(args.runs):
        runs.append(run(args.decisions, args.seed + index, args.profile and index == 0, problem, args.model))
        print(f"decision (run {index + 1} of {args.runs}): p50 {runs[-1]['p50_ms']:.3f} ms, p99 "
              f"{runs[-1]['p99_ms']:.3f} ms over {args.decisions} (target p99 <= {TARGET_P99_MS} ms: "
              f"{'met' if runs[-1]['meets_target'] else 'MISSED'})", flush=True)
    # The first run's fields (what RESULTS.md quotes), with every run's p99 and the verdict over all.
    result = runs[0] | {"runs": args.runs, "p99_ms_per_run": [r["p99_ms"] for r in runs],
                        "meets_target": all(r["meets_target"] for r in runs)}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    for row in result.get("profile_top_own_time", []):
        print(f"  {row['own_us_per_decision']:8.1f} us own {row['calls_per_decision']:5.1f} calls  {row['function']}")
    return result


if __name__ == "__main__":
    main()
