"""Predict latency of each approximator kind (1 row and 100k rows); writes JSON.

Usage: python benchmarks/bench_approximators.py [out.json] [--quick]   (default build/bench_approximators.json)
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from selftrig_ros.core.dp.approximators import make_approximator
from selftrig_ros.core.config import Domain


def best_of(function, repeats, inner):
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            function()
        best = min(best, (time.perf_counter() - start) / inner)
    return best


def main(argv: list[str] | None = None) -> dict:
    torch.set_num_threads(1)  # as in the ROS nodes
    argv = sys.argv[1:] if argv is None else list(argv)
    quick = "--quick" in argv  # smoke mode: 10k rows, fewer repeats
    paths = [a for a in argv if a != "--quick"]
    out = Path(paths[0]) if paths else Path("build/bench_approximators.json")
    rng = np.random.default_rng(0)
    low, high = [-100, -100, -np.pi, 0.2, -0.2], [100, 100, np.pi, 2.4, 2.4]
    row, batch = rng.uniform(low, high, (1, 5)), rng.uniform(low, high, (10_000 if quick else 100_000, 5))
    results = {}
    for kind in ("mlp", "rbf", "grid"):
        approximator = make_approximator({"kind": kind}, domain=Domain(), rng=np.random.default_rng(1))
        results[kind] = {
            "config": approximator.config(),
            "predict_1_row_us": 1e6 * best_of(lambda: approximator.predict(row), 2 if quick else 5, 200 if quick else 2000),
            f"predict_{batch.shape[0] // 1000}k_rows_s": best_of(lambda: approximator.predict(batch), 3, 1),
        }
        print(kind, round(results[kind]["predict_1_row_us"], 1), "us/row;",
              round(results[kind][f"predict_{batch.shape[0] // 1000}k_rows_s"], 3), f"s/{batch.shape[0] // 1000}k")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    return results


if __name__ == "__main__":
    main()
