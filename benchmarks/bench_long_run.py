"""Long run: the recorded graph for an hour of sim time (lockstep) - nothing lost, memory flat, cost in band.

One run of the whole graph with the recorder (every contract topic) for ``--duration`` sim seconds
at ``--rate`` (default 3600 s at 10x: six minutes of wall time), while a thread samples the
resident memory (VmRSS) of every node process every ``--rss-period`` wall seconds. Then:

* streams: ``selftrig_ros.streams.check_streams`` on the bag, per topic expected / recorded /
  repeated (target: every topic complete, nothing repeated);
* memory: per node, the median RSS of the last tenth of the run against the median of the
  first tenth after start-up (target: growth < 10 %);
* cost: the realized discounted cost of the first ``--window`` sim seconds of the bag (the
  discount 0.96^t leaves less than 1 % after 120 s) against the Monte-Carlo band of the core
  simulation of the same policy over the same horizon (``selftrig evaluate --horizon``): mean
  +- 2 standard deviations of ``--episodes`` episodes.

    .venv/bin/python benchmarks/bench_long_run.py [--duration 3600] [--rate 10] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 152  # apart from the test suite's domains (tests run beside benchmarks)
TARGET_RSS_GROWTH = 0.10


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class RssSampler(threading.Thread):
    """Samples VmRSS [KiB] of the graph's processes until stopped: {node: [(wall s, KiB)]}."""

    def __init__(self, graph, period: float) -> None:
        super().__init__(daemon=True)
        self.graph, self.period = graph, period
        self.samples: dict[str, list[tuple[float, int]]] = {}
        self._stopping = threading.Event()

    def run(self) -> None:
        started = time.monotonic()
        while not self._stopping.wait(self.period):
            for name, process in list(self.graph.processes.items()):
                rss = _rss_kib(process.process.pid)
                if rss is not None and process.process.poll() is None:
                    self.samples.setdefault(name, []).append((time.monotonic() - started, rss))

    def stop(self) -> None:
        self._stopping.set()
        self.join()


def rss_growth(samples: list[tuple[float, int]]) -> dict:
    """Median RSS of the first and last tenth (after the first 10 % of samples: start-up)."""
    values = np.array([rss for _t, rss in samples], dtype=np.float64)
    tenth = max(len(values) // 10, 1)
    first, last = np.median(values[tenth:2 * tenth]), np.median(values[-tenth:])
    return {"samples": int(values.size), "first_kib": float(first), "last_kib": float(last),
            "max_kib": float(values.max()), "growth": float(last / first - 1.0)}


def delivery_counts(bag: Path) -> dict:
    """Per topic, what the publishing node counted (published/<topic>) against what the recorder
    counted (received/<topic>), from the last /diagnostics of each in the bag: a loss between
    the two is in transport or at the recorder, a sample the publisher never counted is its own."""
    from selftrig_ros.bagio import read_bag

    last: dict[str, dict[str, str]] = {}
    for entry in read_bag(bag, topics=["/diagnostics"]):
        for status in entry.message.status:
            last[status.name] = {kv.key: kv.value for kv in status.values}
    received = {k.split("/", 1)[1]: int(v) for k, v in last.get("/recorder", {}).items() if k.startswith("received/")}
    published = {}
    for node, values in last.items():
        if node != "/recorder":
            published.update({k.split("/", 1)[1]: int(v) for k, v in values.items() if k.startswith("published/")})
    return {topic.lstrip("/"): {"published": count, "recorded": received.get(topic.lstrip("/"))}
            for topic, count in sorted(published.items())}


def window_cost(bag: Path, window: float, namespace: str | None = None) -> dict:
    """Realized discounted cost of the bag's first ``window`` sim seconds (selftrig report's computation),
    of the robot in ``namespace`` for a fleet bag."""
    from selftrig_ros.bag_series import read_series, tracking_errors
    from selftrig_ros.core.problem import load_problem
    from selftrig_ros.core.evaluation.realized_cost import hold_last, realized_cost

    series = read_series(bag, namespace)
    times, errors = tracking_errors(series)
    keep = times <= window
    times, errors = times[keep], errors[keep]
    inputs = hold_last(series.cmd_t, series.cmd, times, [0.0, 0.0])
    inside = (series.measurement_t >= times[0]) & (series.measurement_t <= times[-1])
    result = realized_cost(times, errors, inputs, series.measurement_t[inside], load_problem("paper", []).cost)
    return {"discounted_cost": float(result.discounted_cost), "transmissions": int(result.transmissions)}


def monte_carlo_band(policy: str, horizon: float, episodes: int, workdir: Path) -> dict:
    out = workdir / "band.json"
    subprocess.run([str(REPO / ".venv" / "bin" / "selftrig"), "evaluate", "--policies", policy, "--horizon",
                    str(horizon), "--episodes", str(episodes), "--json", str(out), "--no-progress"],
                   check=True, stdout=subprocess.DEVNULL)
    summary = json.loads(out.read_text())["policies"][policy]["summary"]["discounted_cost"]
    return {"mean": summary["mean"], "std": summary["std"], "episodes": episodes,
            "low": summary["mean"] - 2 * summary["std"], "high": summary["mean"] + 2 * summary["std"]}


def run(duration: float, rate: float, window: float, episodes: int, rss_period: float, policy: str,
        keep: Path | None = None) -> dict:
    from selftrig_ros.launcher import GRAPH_NODES, Graph, run_overrides
    from selftrig_ros.streams import check_streams

    with tempfile.TemporaryDirectory(prefix="bench_long_") as scratch:
        workdir = Path(scratch) if keep is None else keep
        workdir.mkdir(parents=True, exist_ok=True)
        bag = workdir / "bag"
        nodes = ("recorder",) + GRAPH_NODES
        graph = Graph(domain_id=DOMAIN_ID, log_dir=workdir / "logs", nodes=nodes,
                      overrides=run_overrides(duration=duration, real_time_factor=rate, policy=policy, record=bag))
        sampler = RssSampler(graph, rss_period)
        try:
            graph.start()
            sampler.start()
            result = graph.wait(timeout=120.0 + 3.0 * duration / rate)
        finally:
            sampler.stop()
            graph.stop()
        record = {"duration_sim_s": duration, "real_time_factor": rate, "policy": policy, "exit_ok": result.ok,
                  "problems": result.problems, "wall_s": result.wall_seconds}
        check = check_streams(bag, duration=duration)
        record["streams"] = {topic: {"expected": r.expected, "recorded": r.recorded, "repeated": r.repeated}
                             for topic, r in check.reports.items()}
        record["streams_complete"] = check.complete
        record["incomplete"] = [r.describe() for r in check.reports.values() if not r.complete]
        record["unscheduled_at_s"] = [t / 1e9 for t in check.unscheduled[:20]]
        record["repeated_samples"] = sum(r.repeated for r in check.reports.values())
        record["unscheduled_transmissions"] = len(check.unscheduled)
        record["delivery"] = delivery_counts(bag)
        record["rss"] = {name: rss_growth(samples) for name, samples in sampler.samples.items() if len(samples) >= 20}
        record["rss_flat"] = all(r["growth"] < TARGET_RSS_GROWTH for r in record["rss"].values())
        record["cost_window_s"] = window
        record["cost"] = window_cost(bag, window)
        record["band"] = monte_carlo_band(policy, window, episodes, workdir)
        record["cost_in_band"] = record["band"]["low"] <= record["cost"]["discounted_cost"] <= record["band"]["high"]
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="sim seconds (default 3600)")
    parser.add_argument("--rate", type=float, default=10.0, help="real-time factor (default 10)")
    parser.add_argument("--window", type=float, default=120.0, help="sim seconds of the cost comparison")
    parser.add_argument("--episodes", type=int, default=30, help="Monte-Carlo episodes of the band")
    parser.add_argument("--rss-period", type=float, default=2.0, help="wall seconds between RSS samples")
    parser.add_argument("--policy", default="adp", choices=("adp", "tau_max"))
    parser.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the bag and the logs in this new directory")
    args = parser.parse_args(argv)
    if args.keep is not None and args.keep.exists():
        parser.error(f"--keep {args.keep} exists")
    if not (args.duration > 0 and args.rate > 0 and 0 < args.window <= args.duration and args.episodes >= 2):
        parser.error("need duration, rate > 0, 0 < window <= duration and episodes >= 2")
    record = run(args.duration, args.rate, args.window, args.episodes, args.rss_period, args.policy, args.keep)
    text = json.dumps(record, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    ok = record["exit_ok"] and record["streams_complete"] and record["rss_flat"] and record["cost_in_band"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
