"""Run every benchmark in one process, side by side, and write results.json and RESULTS.md.

Each benchmark is a script in this directory with ``main(argv) -> dict``; this runner calls them
in turn with its own arguments (each also writes its JSON under build/bench/), then writes

* ``--out`` (default benchmarks/results.json): machine facts (nproc, load average at start and
  end, python / numpy / scipy / torch versions, date, git commit) and every benchmark's dict;
* RESULTS.md beside it: the summary table (medians, percentiles and ratios with their targets).

Training is not run here (it takes minutes): its wall time to the stopping rule is read from the
model card models/value_net.json when present.

``--merge`` keeps the other benchmarks of an existing ``--out`` and replaces only those run now;
each benchmark's date, commit and load average are kept with it (``measured``), and RESULTS.md
says which were measured when.

    .venv/bin/python benchmarks/run_all.py [--only bellman,decision] [--merge] [--quick] [--out FILE]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

# name -> (module, full arguments, --quick arguments); the order is the run order.
BENCHMARKS = {
    "bellman": ("bench_bellman", ["--states", "20000", "--naive-states", "20"], ["--states", "200", "--naive-states", "2"]),
    "decision": ("bench_decision", ["--decisions", "5000", "--runs", "5", "--profile"], ["--decisions", "200"]),
    # The cost bank between two network members (S = 1 and 10, both evaluated): its slowest decision.
    "decision_bank": ("bench_decision", ["--decisions", "5000", "--runs", "5", "--model", "models/value_net_tradeoff_s.pt",
                                         "--problem", "tradeoff", "--sampling-cost", "3"],
                      ["--decisions", "200", "--model", "models/value_net_tradeoff_s.pt", "--problem", "tradeoff",
                       "--sampling-cost", "3"]),
    "training": (None, [], []),
    "filter": ("bench_filter", ["--steps", "5000"], ["--steps", "2000", "--particles", "100"]),
    "taumax": ("bench_taumax", [], ["--batch", "1000"]),
    "approximators": ("bench_approximators", [], ["--quick"]),
    "simulation": ("bench_simulation", ["--episodes", "20"], ["--episodes", "1"]),
    "graph": ("bench_graph", [], ["--rates", "20", "--duration", "3", "--latency-duration", "6",
                                  "--latency-rates", "20", "--realtime-priority", "0"]),
    "transport": ("bench_transport", ["--round-trips", "500"], ["--round-trips", "30"]),
    "fleet": ("bench_fleet", [], ["--robots", "2", "--executors", "events", "--duration", "11",
                                  "--compare-policy", "none", "--cost-robots", "0"]),
    "recorder": ("bench_recorder", ["--duration", "60", "--rates", "2000", "--domain-id", "90"],
                 ["--duration", "1", "--rates", "2000", "--domain-id", "90"]),
}
OUT_OPTION = {"bench_approximators": None}  # takes its output path positionally


def machine_facts() -> dict:
    import numpy
    import scipy
    import torch

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                                check=False).stdout.strip()
    except OSError:
        commit = ""
    return {"date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "nproc": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "numpy": numpy.__version__, "scipy": scipy.__version__, "torch": torch.__version__,
            "git_commit": commit, "load_average_start": list(os.getloadavg())}


def training_from_card() -> dict:
    """Wall time to the stopping rule as recorded by ``selftrig train`` (not re-run here)."""
    from selftrig_ros.core.paths import default_models_dir

    path = default_models_dir() / "value_net.json"
    if not path.exists():
        return {"source": f"{path} missing: no trained network, nothing to report", "available": False}
    card = json.loads(path.read_text())
    return {"source": f"model card {path.name} (written by `selftrig train`, not re-run by the benchmark)",
            "available": True, "wall_time_s": card.get("wall_time_s"), "steps": card.get("steps"),
            "converged": card.get("converged"), "torch_version": card.get("torch_version")}


def run_benchmark(name: str, quick: bool, build_dir: Path) -> dict:
    module_name, full, smoke = BENCHMARKS[name]
    if module_name is None:
        return training_from_card()
    out = build_dir / f"{name}.json"
    out.unlink(missing_ok=True)
    argv = list(smoke if quick else full)
    argv += [str(out)] if module_name in OUT_OPTION else ["--out", str(out)]
    # A fresh interpreter per benchmark: the environment it documents (one OpenBLAS thread for
    # the decision, as in the nodes) only takes effect before numpy loads, and no benchmark
    # inherits another's threads, caches or garbage.
    completed = subprocess.run([sys.executable, str(HERE / f"{module_name}.py"), *argv], cwd=REPO, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{module_name}.py exited with code {completed.returncode}")
    return json.loads(out.read_text())


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:,.0f}"
    return str(value)


def _met(flag) -> str:
    return "n/a" if flag is None else ("yes" if flag else "**no**")


def summary_rows(results: dict) -> list[tuple[str, str, str, str]]:
    """(quantity, measured, target, met) per headline number of the benchmarks that ran."""
    rows = []
    r = results.get("bellman")
    if r and "error" not in r:
        check = r["cross_check"]
        rows.append(("Bellman backups/s, batched BellmanOperator", f"{_fmt(r['batched']['backups_per_s'])} states/s "
                     f"({_fmt(r['batched']['state_tau_node_evaluations_per_s'])} state x tau x node/s, "
                     f"{r['batched']['states']} states)", "", ""))
        rows.append(("Bellman backups/s, naive solve_ivp + minimize_scalar", f"{_fmt(r['naive']['backups_per_s'])} states/s "
                     f"({_fmt(r['naive']['state_tau_node_evaluations_per_s'])} state x tau x node/s, "
                     f"{r['naive']['states']} states)", "", ""))
        rows.append(("Bellman speed-up (same states, per state)", f"{r['speedup']:.0f}x", f">= {r['target_speedup']:.0f}x",
                     _met(r["meets_target"])))
        rows.append(("Bellman cross-check (max relative diff, Q at same tau / V)",
                     f"{check['q_at_naive_tau_max_relative_difference']:.1e} / {check['v_max_relative_difference']:.1e}",
                     f"<= {check['q_tolerance_relative']:.0e} / {check['v_tolerance_relative']:.0e}", _met(check["passed"])))
    for key, what in (("decision", "ADP decision latency"), ("decision_bank", "ADP decision latency, cost bank")):
        r = results.get(key)
        if r and "error" not in r:
            per_run = ", ".join(f"{p:.3f}" for p in r.get("p99_ms_per_run", [r["p99_ms"]]))
            rows.append((f"{what} ({r['value_function']}), 1 thread ({r['decisions']} decisions), p50 / p99; "
                         f"p99 of each of {r.get('runs', 1)} runs in a row",
                         f"{r['p50_ms']:.3f} / {r['p99_ms']:.3f} ms; {per_run} ms", f"p99 <= {r['target_p99_ms']:g} ms in each",
                         _met(r["meets_target"])))
    r = results.get("training")
    if r and "error" not in r:
        measured = (f"{_fmt(r['wall_time_s'])} s, {r['steps']} steps, converged={r['converged']}" if r["available"]
                    else "no model card")
        rows.append(("Training wall time to the stopping rule (from the model card)", measured, "", ""))
    r = results.get("filter")
    if r and "error" not in r:
        rows.append((f"Particle filter predict+update+resample, {r['particles']} particles, median / p99",
                     f"{r['median_ms']:.3f} / {r['p99_ms']:.3f} ms", f"median <= {r['target_median_ms']:g} ms",
                     _met(r["meets_target"])))
    r = results.get("graph")
    if r and "error" not in r:
        for mode, label in (("lockstep", "lockstep (default)"), ("free_running", "free-running")):
            runs = [run for run in r["runs"] if run["lockstep"] == (mode == "lockstep")]
            target, met = f"achieved >= {r['target_rate']:g}x", _met(r["meets_rate_target"][mode])
            if mode == "free_running":  # a delay emulator: sim delay = wall latency x rate (bench_graph docstring)
                target, met = "(emulates delay)", ""
            rows.append((f"Graph: highest achieved real-time factor keeping schedule, {label}",
                         f"{_fmt(r['highest_achieved_rate_kept_schedule'][mode], 2)}x (per nominal rate: max lateness ms, "
                         "unscheduled transmissions, achieved rate: "
                         + "; ".join(f"{run['real_time_factor']:g}x: {_fmt(run.get('max_lateness_ms'))}, "
                                     f"{run.get('unscheduled_transmissions')}, "
                                     f"{_fmt(run.get('achieved_real_time_factor'), 2)}x" for run in runs) + ")",
                         target, met))
        headline_rate = r["latency"]["real_time_factor"]
        for lat in r["latency_runs"]:
            arrival, priority = lat["recorder_arrival"], lat.get("realtime_priority", 0)
            judged = lat["real_time_factor"] == headline_rate
            scheduling = f"filter + controller SCHED_FIFO {priority}" if priority else "default scheduling"
            rows.append((f"Graph: measurement -> cmd_vel wall latency, publish to publish, p50 / p99 ({lat['samples']} "
                         f"samples, {lat['real_time_factor']:g}x lockstep, {scheduling})",
                         f"{_fmt(lat['p50_ms'])} / {_fmt(lat['p99_ms'])} ms (arrival at the recorder: "
                         f"{_fmt(arrival['p50_ms'])} / {_fmt(arrival['p99_ms'])} ms)",
                         f"p99 <= {lat['target_p99_ms']:g} ms" if judged else "(stress run)",
                         _met(lat["meets_target"]) if judged else ""))
        if r.get("realtime_refusal") not in (None, "not requested"):
            rows.append(("Graph latency under SCHED_FIFO", f"not run: {r['realtime_refusal']}", "", ""))
    r = results.get("transport")
    if r and "error" not in r:
        rows.append((f"rclpy round trip between two processes (the floor: 2 hops), p50 / p99 ({r['round_trips']} trips)",
                     f"{_fmt(r['round_trip_p50_ms'])} / {_fmt(r['round_trip_p99_ms'])} ms", "", ""))
    r = results.get("fleet")
    if r and "error" not in r:
        for row in r["rows"]:
            by_node = ", ".join(f"{k} {v:.2f}" for k, v in row["cores_by_node"].items())
            mode = row.get("mode", "lockstep")
            rows.append((f"Fleet of {row['robots']} at real time, {mode}, {row['policy']}, {row['executor']} executor",
                         f"{row['sim_per_wall']:.3f} sim s per wall s, {row['lockstep_timeouts']} lockstep timeouts, "
                         + (", ".join(f"{v} {k.replace('_', ' ')}" for k, v in row["missed"].items()) + ", "
                            if "missed" in row else "") +
                         f"{row['cores']:.2f} cores ({by_node}), {row['tx_per_s']:.1f} transmissions/s",
                         f">= {r['keep_ratio']:g} sim/wall, 0 timeouts, 0 missed", _met(row["keeps_schedule"])))
        if r.get("costs"):
            c = r["costs"]
            rows.append((f"Fleet of {c['robots']}, recorded at {c['real_time_factor']:g}x: cost of each robot "
                         f"({c['duration']:g} s)", ", ".join(f"{k} {v['discounted_cost']:.1f}"
                                                             for k, v in c["per_robot"].items()),
                         f"in the single-robot band {c['band']['low']:.1f} - {c['band']['high']:.1f}, streams complete",
                         _met(c["ok"] and all(v["in_band"] and v["streams_complete"] for v in c["per_robot"].values()))))
        rows.append(("Fleet: largest keeping schedule at real time (per mode and executor)",
                     ", ".join(f"{k}: {v}" for k, v in r["largest_fleet_keeping_schedule"].items()),
                     f">= {r['target_robots']} robots", _met(r["meets_target"])))
    r = results.get("recorder")
    if r and "error" not in r:
        for run in r["runs"]:
            rows.append((f"Recorder at {run['target_rate_hz']:g} Hz aggregate for {run['duration_s']:g} s",
                         f"{run['lost']} lost of {run['published']}", "0 lost at >= 2000 Hz for 60 s",
                         _met(run["lost"] == 0 and run["exit_code"] == 0 and run["duration_s"] >= 60)))
    r = results.get("taumax")
    if r and "error" not in r:
        rows.append(("tau_max lookup, one state (constant / mati / lmi)",
                     " / ".join(f"{r['results'][k]['single_state_ms'] * 1e3:.1f}" for k in ("constant", "mati", "lmi"))
                     + " us", f"< {r['target_single_state_ms']:g} ms",
                     _met(all(v["meets_target"] for v in r["results"].values()))))
    r = results.get("approximators")
    if r and "error" not in r:
        rows.append(("Approximator predict, 1 row (mlp / rbf / grid)",
                     " / ".join(f"{r[k]['predict_1_row_us']:.1f}" for k in ("mlp", "rbf", "grid")) + " us", "", ""))
    r = results.get("simulation")
    if r and "error" not in r:
        rows.append(("Episode simulation (12 s case study), tau_max policy, median",
                     f"{r['policies']['tau_max']['median_episode_s'] * 1e3:.1f} ms",
                     f"< {r['target_tau_max_episode_s'] * 1e3:.0f} ms", _met(r["meets_target"])))
    for name, r in results.items():
        if "error" in r:
            rows.append((f"{name}: FAILED to run", r["error"].splitlines()[-1], "", "**no**"))
    return rows


#: Machine facts that differ between runs, kept per benchmark when results are merged.
MEASURED_KEYS = ("date_utc", "git_commit", "load_average_start", "load_average_end")


def merged(previous: dict, current: dict) -> dict:
    """``current`` with the benchmarks of ``previous`` that it did not run (and their ``measured``
    facts: a document without them measured all of its benchmarks with its own machine facts)."""
    kept = [name for name in previous.get("results", {}) if name not in current["results"]]
    measured = previous.get("measured") or {name: {key: previous["machine"].get(key) for key in MEASURED_KEYS}
                                           for name in previous.get("results", {})}
    document = dict(current)
    document["results"] = {**{name: previous["results"][name] for name in kept}, **current["results"]}
    document["measured"] = {**{name: measured[name] for name in kept}, **current["measured"]}
    document["benchmarks"] = kept + current["benchmarks"]
    document["benchmark_wall_s"] = {**{name: previous.get("benchmark_wall_s", {}).get(name) for name in kept},
                                    **current["benchmark_wall_s"]}
    return document


def results_markdown(document: dict) -> str:
    machine = document["machine"]
    start, end = machine["load_average_start"], machine["load_average_end"]
    notes = [
        f"Measured {machine['date_utc']} on {machine['nproc']} cores ({machine['platform']}), Python "
        f"{machine['python']}, numpy {machine['numpy']}, scipy {machine['scipy']}, torch {machine['torch']}, "
        f"commit {machine['git_commit'][:10]}{' (quick smoke mode: tiny sizes, not results)' if document['quick'] else ''}.",
        f"The machine is shared: load average (1/5/15 min) {start[0]:.2f}/{start[1]:.2f}/{start[2]:.2f} at the start and "
        f"{end[0]:.2f}/{end[1]:.2f}/{end[2]:.2f} at the end of the {document['wall_s']:.0f} s run; with a load above "
        f"the core count, tail percentiles (p99) include waits for a core.",
    ]
    results = document["results"]
    by_run: dict[tuple, list[str]] = {}
    for name, facts in document.get("measured", {}).items():
        by_run.setdefault((facts["date_utc"], facts["git_commit"]), []).append(name)
    if len(by_run) > 1:  # merged (--merge): say which rows come from which run
        notes.append("Merged from several runs: " + "; ".join(
            f"{', '.join(names)} measured {date} (commit {(commit or '')[:10]})"
            for (date, commit), names in sorted(by_run.items())) + "; the machine facts above are the latest run's.")
    if "bellman" in results and "error" not in results["bellman"]:
        notes.append(f"Bellman value function: {results['bellman']['value_function']}.")
    if "decision" in results and "error" not in results["decision"]:
        notes.append(f"Decision value function: {results['decision']['value_function']}.")
        if results["decision"].get("profile_top_own_time"):
            top = results["decision"]["profile_top_own_time"][:5]
            notes.append("Decision profile (cProfile, own time per decision): "
                         + "; ".join(f"{row['function']} {row['own_us_per_decision']:.0f} us" for row in top) + ".")
    if "graph" in results and "error" not in results["graph"]:
        notes.append(f"Graph controller policy: {results['graph']['policy']}; lockstep holds sim time at each "
                     "transmission until the controller answered (lateness 0 by construction, slowness shows as a "
                     "lower achieved rate), free-running never waits.")
    lines = ["| Quantity | Measured | Target | Met |", "|---|---|---|---|"]
    lines += [f"| {q} | {m} | {t} | {ok} |" for q, m, t, ok in summary_rows(results)]
    return "# Benchmark results\n\n" + "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "results.json")
    parser.add_argument("--only", default=None, metavar="NAME[,NAME]",
                        help=f"run a subset of: {', '.join(BENCHMARKS)}")
    parser.add_argument("--quick", action="store_true", help="smoke mode: tiny sizes (for tests, not results)")
    parser.add_argument("--merge", action="store_true",
                        help="keep the other benchmarks of an existing --out, replace those run now")
    args = parser.parse_args(argv)
    names = list(BENCHMARKS)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in BENCHMARKS]
        if unknown:
            parser.error(f"unknown benchmark(s) {', '.join(unknown)}; choose from {', '.join(BENCHMARKS)}")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_LOG_DIR", str(REPO / "build" / "ros_log"))
    build_dir = REPO / "build" / ("bench_quick" if args.quick else "bench")
    build_dir.mkdir(parents=True, exist_ok=True)
    machine = machine_facts()
    started = time.perf_counter()
    results, seconds = {}, {}
    for name in names:
        print(f"== {name}", flush=True)
        began = time.perf_counter()
        try:
            results[name] = run_benchmark(name, args.quick, build_dir)
        except Exception:  # one broken benchmark must not hide the others' numbers
            results[name] = {"error": traceback.format_exc()}
            print(results[name]["error"], file=sys.stderr)
        seconds[name] = time.perf_counter() - began
    machine["load_average_end"] = list(os.getloadavg())
    measured = {name: {key: machine[key] for key in MEASURED_KEYS} for name in names}
    document = {"machine": machine, "quick": args.quick, "benchmarks": names, "wall_s": time.perf_counter() - started,
                "benchmark_wall_s": seconds, "results": results, "measured": measured}
    if args.merge and args.out.is_file():
        document = merged(json.loads(args.out.read_text()), document)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=2, default=str) + "\n")
    markdown = results_markdown(document)
    args.out.with_name("RESULTS.md").write_text(markdown)
    print(markdown)
    print(f"wrote {args.out} and {args.out.with_name('RESULTS.md')} in {document['wall_s']:.0f} s")
    return 1 if any("error" in r for r in results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
