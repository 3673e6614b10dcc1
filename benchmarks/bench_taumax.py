"""Runtime cost of the tau_max providers (not a pytest).

Times one call on a single state and one on a batch of 100k states (uniform over the Domain
box of w_hat) for each provider, with perf_counter_ns, median of repeated calls. Target: one
state well below 1 ms.

    .venv/bin/python benchmarks/bench_taumax.py [--out benchmarks/results_taumax.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.stability.taumax import make_tau_max

TARGET_SINGLE_MS = 1.0


def median_ms(function, argument, repeats: int) -> float:
    durations = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        function(argument)
        durations.append(time.perf_counter_ns() - start)
    return float(np.median(durations)) / 1e6


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("results_taumax.json"))
    parser.add_argument("--batch", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    problem = ProblemConfig()
    rng = np.random.default_rng(args.seed)
    batch = np.column_stack([rng.uniform(*problem.domain.v_r_range, args.batch),
                             rng.uniform(*problem.domain.w_r_range, args.batch)])
    single = np.array([[1.0, 1.0]])
    results = {}
    for name in ("constant", "mati", "lmi"):
        start = time.perf_counter_ns()
        provider = make_tau_max(name, problem)
        construction_ms = (time.perf_counter_ns() - start) / 1e6
        single_ms = median_ms(provider, single, 2000)
        results[name] = {"construction_ms": construction_ms, "single_state_ms": single_ms,
                         f"batch_{args.batch}_ms": median_ms(provider, batch, 20),
                         "meets_target": single_ms < TARGET_SINGLE_MS}
    report = {"benchmark": "tau_max providers", "target_single_state_ms": TARGET_SINGLE_MS,
              "python": platform.python_version(), "cpu_count": os.cpu_count(), "results": results}
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
