"""Latency of one particle-filter cycle: predict + update + forced resample (not a pytest).

The filter runs in closed loop on the case-study schedule (truth by core.dynamics.model.flow, uniform
e_w and nu, u = control_law(filter mean, w_hat)) so that the cloud stays consistent with the
measurements, as in operation; only the three filter calls are timed, with perf_counter_ns.
Target: median <= 1 ms for 1000 particles.

    .venv/bin/python benchmarks/bench_filter.py [--out benchmarks/results_filter.json]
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
from selftrig_ros.core.dynamics.model import control_law, flow, wrap_angle
from selftrig_ros.core.estimation.particle_filter import FilterSettings, ParticleFilter
from selftrig_ros.core.dynamics.reference import ReferenceSchedule

TARGET_MEDIAN_MS = 1.0


def run(steps: int, particles: int, interval: float, resampler: str, seed: int) -> dict:
    problem = ProblemConfig()
    settings = FilterSettings(n_particles=particles, resampler=resampler)
    pf = ParticleFilter(problem=problem, settings=settings, rng=np.random.default_rng([seed, 1]))
    world = np.random.default_rng([seed, 0])
    e_w_half = np.asarray(problem.noise.e_w_half_width)
    nu_half = np.asarray(problem.noise.nu_half_width)
    schedule = ReferenceSchedule.case_study()
    period = schedule.starts[-1] + 3.2  # replay the schedule: (2, 2) for 3.2 s, then restart

    def measure(x: np.ndarray) -> np.ndarray:
        y_hat = x + world.uniform(-nu_half, nu_half)
        y_hat[2] = wrap_angle(y_hat[2])
        return y_hat

    x = np.array([0.6, -0.4, 0.5])
    estimate = pf.initialise(measure(x))
    durations_ns = np.empty(steps, dtype=np.int64)
    reinitialisations = 0
    for k in range(steps):
        w_hat = schedule.nominal((k * interval) % period)[0]
        u = control_law(estimate.mean[None], w_hat[None], problem.gains)[0]
        w_true = w_hat - world.uniform(-e_w_half, e_w_half)
        x = flow(x[None], u[None], w_true[None], np.array([interval]))[0]
        y_hat = measure(x)
        start = time.perf_counter_ns()
        pf.predict(u, w_hat, interval)
        estimate = pf.update(y_hat)
        pf.resample()
        durations_ns[k] = time.perf_counter_ns() - start
        reinitialisations += estimate.reinitialised
    ms = durations_ns / 1e6
    return {
        "benchmark": "particle_filter predict+update+forced resample",
        "particles": particles,
        "resampler": resampler,
        "steps": steps,
        "interval_s": interval,
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "min_ms": float(ms.min()),
        "target_median_ms": TARGET_MEDIAN_MS,
        "meets_target": bool(np.median(ms) <= TARGET_MEDIAN_MS),
        "reinitialisations": int(reinitialisations),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        # The machine is shared: a high load explains a long p99 tail.
        "load_average_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results_filter.json")
    parser.add_argument("--steps", type=int, default=5000, help="timed cycles (>= 2000)")
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--interval", type=float, default=0.1, help="transmission interval [s]")
    parser.add_argument("--resampler", choices=("systematic", "stratified"), default="systematic")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.steps < 2000:
        parser.error(f"--steps must be >= 2000, got {args.steps}")
    result = run(args.steps, args.particles, args.interval, args.resampler, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"particle filter n={result['particles']} ({result['resampler']}): predict+update+resample "
        f"median {result['median_ms']:.3f} ms, p99 {result['p99_ms']:.3f} ms over {result['steps']} steps "
        f"(target <= {TARGET_MEDIAN_MS} ms: {'met' if result['meets_target'] else 'MISSED'}) -> {args.out}"
    )
    return result


if __name__ == "__main__":
    main()
