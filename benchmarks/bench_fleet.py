"""Fleet capacity: how many robots keep schedule at real time on this machine, and where the CPU goes.

For each fleet size N, executor (nodes.runtime.EXECUTORS) and mode (lockstep, free-running), one
run of the graph at real-time factor 1 (``selftrig graph --robots N``: one plant_sim, a reference
generator, filter and controller per robot), no recorder. Measured side by side in one invocation:

* ``sim_per_wall``: sim seconds per wall second over the steady window, from /clock as this
  process receives it. Lockstep holds sim time at every transmission until the answer came, so
  a graph that cannot keep up runs slower than real time instead of losing samples; the lockstep
  runs set plant_sim's ``catch_up`` (holds made up afterwards). Free-running, sim time follows
  the wall clock and a late answer shows as a late schedule instead.
* ``lockstep_timeouts``: lockstep waits that expired (the plant's log); any is a missed answer.
* ``missed``: the plant's counts (its last /diagnostics) of schedules that arrived after their
  instant (``late_schedules``), of transmissions at the fallback interval because no schedule
  came (``fallback_transmissions``) and of watchdog stops, summed over the robots.
* ``cores``: CPU seconds of every process of the run per wall second over the steady window
  (from ``STEADY_SKIP`` s after the start of sim time to ``STEADY_SKIP`` s before its end), and
  the share of each kind of node.
* ``tx_per_s``: transmissions of the whole fleet per sim second on the shared network (the
  plant's count).
* ``costs``: one recorded run of ``--cost-robots`` robots at 4x: every robot's realized cost
  against the single-robot Monte-Carlo band, and its streams' completeness.

A fleet size *keeps schedule* when sim_per_wall >= 0.97, no lockstep wait expired and nothing
was missed.

    .venv/bin/python benchmarks/bench_fleet.py --robots 1 2 4 8 --executors single events --modes lockstep free

The last row runs the largest fleet with ``--compare-policy`` (periodic, the parameter file's
period), for the network load (transmissions per second of the whole fleet) against adp's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

from selftrig_ros.launcher import GRAPH_NODES, Graph, run_overrides

DOMAIN_ID = 152
STEADY_SKIP = 5.0
KEEP_RATIO = 0.97
TARGET_ROBOTS = 8
_LOG_STAMP = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] \[plant_sim\]: (.*)$")
_TRANSMISSIONS = re.compile(r"reached after (\d+) transmissions")
#: The plant's /diagnostics counters (per robot, prefixed robotk/ in a fleet) of a missed schedule.
MISSED_KEYS = ("late_schedules", "fallback_transmissions", "watchdog_stops")


def _cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _plant_events(log: Path) -> dict[str, float]:
    events: dict[str, float] = {}
    timeouts = 0
    for line in log.read_text(errors="replace").splitlines():
        match = _LOG_STAMP.match(line)
        if not match:
            continue
        stamp, text = float(match.group(1)), match.group(2)
        if text.startswith("graph ready"):
            events["ready"] = stamp
        elif text.startswith("duration"):
            events["end"] = stamp
            events["transmissions"] = int(_TRANSMISSIONS.search(text).group(1))
        elif "timed out" in text:
            timeouts += 1
    events["timeouts"] = timeouts
    return events


class ClockWatch:
    """The latest /clock and the plant's latest /diagnostics values of the run, in this process
    (a private rclpy context on the run's domain)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock

        from selftrig_ros.nodes.messages import stamp_ns, topic_qos
        from selftrig_ros.topics import CLOCK

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("bench_fleet_clock", context=self.context)
        self.sim_ns = 0
        self.node.create_subscription(Clock, CLOCK, lambda msg: setattr(self, "sim_ns", stamp_ns(msg.clock)),
                                      topic_qos(CLOCK, 100))
        self.plant_values: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diagnostics(self, array) -> None:
        for status in array.status:
            if status.name.lstrip("/").endswith("plant_sim"):
                self.plant_values.update({kv.key: kv.value for kv in status.values})

    def missed(self) -> dict[str, int]:
        """Missed schedules summed over the robots, per key of :data:`MISSED_KEYS` (the plant's latest counts)."""
        totals = dict.fromkeys(MISSED_KEYS, 0)
        for key, value in self.plant_values.items():
            name = key.rsplit("/", 1)[-1]
            if name in totals:
                totals[name] += int(value)
        return totals

    def spin_until(self, deadline: float) -> None:
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0.0)))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def run_one(robots: int, executor: str, policy: str, duration: float, log_root: Path, domain_id: int,
            mode: str = "lockstep", clock_rate: float | None = None) -> dict:
    log_dir = log_root / f"{mode}_{executor}_{policy}_{robots}" / f"clock_{clock_rate or 'default'}"
    overrides = run_overrides(duration=duration, real_time_factor=1.0, policy=policy, executor=executor)
    overrides["plant_sim"]["lockstep"] = mode == "lockstep"
    if clock_rate is not None:
        overrides["plant_sim"]["clock_rate"] = clock_rate
    if mode == "lockstep":
        overrides["plant_sim"]["catch_up"] = True  # holds made up: sim time keeps pace with real time
    graph = Graph(domain_id=domain_id, log_dir=log_dir, overrides=overrides, nodes=GRAPH_NODES, robots=robots)
    plant_log = log_dir / "plant_sim.log"
    samples: list[tuple[float, int, dict[str, float]]] = []  # (wall, sim ns, CPU seconds by process)
    clock = ClockWatch(domain_id)
    try:
        graph.start()
        deadline = time.monotonic() + 240.0 + 3.0 * duration  # beyond the plant's startup_timeout
        while not (plant_log.exists() and "ready" in _plant_events(plant_log)):
            if time.monotonic() > deadline:
                raise RuntimeError(f"{robots} robots ({executor}): the graph did not start")
            clock.spin_until(time.monotonic() + 0.1)
        started = time.monotonic()
        for when in (STEADY_SKIP, duration - STEADY_SKIP):  # wall seconds after the start of sim time
            clock.spin_until(started + when)
            samples.append((time.monotonic(), clock.sim_ns,
                            {key: _cpu_seconds(p.process.pid) for key, p in graph.processes.items()}))
        # Spin to the end (the plant's /diagnostics, its last one sent as it finishes), then stop all.
        plant, end_by = graph.processes["plant_sim"].process, time.monotonic() + 60.0 + 3.0 * duration
        while plant.poll() is None and time.monotonic() < end_by:
            clock.spin_until(time.monotonic() + 0.1)
        clock.spin_until(time.monotonic() + 0.5)
        result = graph.wait(timeout=max(end_by - time.monotonic(), 0.0))
    finally:
        graph.stop()
        clock.close()
    events = _plant_events(plant_log)
    (t0, sim0, first), (t1, sim1, last) = samples
    per_kind: dict[str, float] = {}
    for key in first:
        if first[key] is not None and last[key] is not None:
            kind = key.split("/")[-1]
            per_kind[kind] = per_kind.get(kind, 0.0) + (last[key] - first[key]) / (t1 - t0)
    # Over the steady window, from the clock itself: start-up and the end of the run excluded.
    sim_per_wall = (sim1 - sim0) / 1e9 / (t1 - t0)
    missed = clock.missed()
    if not clock.plant_values:
        raise RuntimeError(f"{robots} robots ({mode}, {executor}): no /diagnostics of plant_sim received")
    keeps = result.ok and sim_per_wall >= KEEP_RATIO and events["timeouts"] == 0 and not any(missed.values())
    return {"robots": robots, "executor": executor, "policy": policy, "mode": mode, "clock_rate": clock_rate,
            "ok": result.ok,
            "sim_per_wall": round(sim_per_wall, 3),
            "tx_per_s": round(events.get("transmissions", 0) / duration, 3),
            "lockstep_timeouts": events["timeouts"], "missed": missed, "cores": round(sum(per_kind.values()), 3),
            "cores_per_robot": round(sum(per_kind.values()) / robots, 3),
            "cores_by_node": {k: round(v, 3) for k, v in sorted(per_kind.items())}, "keeps_schedule": keeps,
            "problems": result.problems}


def fleet_costs(robots: int, duration: float, rate: float, episodes: int, log_root: Path, domain_id: int) -> dict:
    """One recorded lockstep run of ``robots`` at ``rate``: each robot's realized discounted cost
    against the single-robot Monte-Carlo band of the core simulator (mean +- 2 std over
    ``episodes`` episodes of the same horizon; bench_long_run's computation)."""
    from bench_long_run import monte_carlo_band, window_cost

    from selftrig_ros.launcher import robot_names
    from selftrig_ros.streams import check_streams

    log_dir = log_root / f"costs_{robots}"
    bag = log_dir / "bag"
    if bag.exists():
        import shutil

        shutil.rmtree(bag)
    overrides = run_overrides(duration=duration, real_time_factor=rate, policy="adp", record=str(bag))
    graph = Graph(domain_id=domain_id, log_dir=log_dir, overrides=overrides, nodes=("recorder",) + GRAPH_NODES,
                  robots=robots)
    try:
        graph.start()
        result = graph.wait(timeout=120.0 + 3.0 * duration / rate)
    finally:
        graph.stop()
    band = monte_carlo_band("adp", duration, episodes, log_dir)
    per_robot = {}
    for name in robot_names(robots):
        namespace = f"/{name}"
        cost = window_cost(bag, duration, namespace)["discounted_cost"]
        per_robot[name] = {"discounted_cost": round(cost, 3), "in_band": band["low"] <= cost <= band["high"],
                           "streams_complete": check_streams(bag, duration=duration, namespace=namespace).complete}
    return {"robots": robots, "duration": duration, "real_time_factor": rate, "ok": result.ok, "band": band,
            "per_robot": per_robot}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--executors", nargs="+", default=["single", "events"], choices=("single", "events"))
    parser.add_argument("--modes", nargs="+", default=["lockstep", "free"], choices=("lockstep", "free"),
                        help="plant_sim lockstep (default) or free-running (lockstep false)")
    parser.add_argument("--compare-policy", default="periodic", choices=("tau_max", "periodic", "event", "none"),
                        help="also run the largest fleet with this policy (last executor): the network load "
                             "against adp's")
    parser.add_argument("--duration", type=float, default=30.0, help="sim seconds per run (> 2 x STEADY_SKIP)")
    parser.add_argument("--clock-rates", type=float, nargs="+", default=[None],
                        help="plant_sim clock_rate values to run side by side [Hz of sim time] (default: the "
                             "parameter file's); every node reads /clock, so its rate sets most wake-ups")
    parser.add_argument("--cost-robots", type=int, default=4, help="fleet size of the recorded cost run (0: none)")
    parser.add_argument("--cost-duration", type=float, default=12.0, help="sim seconds of the cost run")
    parser.add_argument("--cost-episodes", type=int, default=100, help="Monte-Carlo episodes of the cost band")
    parser.add_argument("--log-dir", type=Path, default=Path("build/bench_fleet"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results_fleet.json"))
    args = parser.parse_args(argv)
    if args.duration <= 2 * STEADY_SKIP:
        parser.error(f"--duration must exceed {2 * STEADY_SKIP:g} s")
    rows = []
    for robots in args.robots:
        for mode in args.modes:  # side by side: every mode and executor at each size before the next
            for executor in args.executors:
                for clock_rate in args.clock_rates:
                    # A domain per run: a node that left without the DDS teardown (a reader did not
                    # acknowledge in time, nodes.runtime.shutdown) is a ghost in its domain for its
                    # lease, and an 8-robot run after such a run did not start within 60 s.
                    rows.append(run_one(robots, executor, "adp", args.duration, args.log_dir, DOMAIN_ID + len(rows),
                                        mode, clock_rate))
                    print(json.dumps(rows[-1]), flush=True)
    if args.compare_policy != "none":
        rows.append(run_one(max(args.robots), args.executors[-1], args.compare_policy, args.duration, args.log_dir,
                            DOMAIN_ID + len(rows), args.modes[0]))
        print(json.dumps(rows[-1]), flush=True)
    costs = None
    if args.cost_robots:
        costs = fleet_costs(args.cost_robots, args.cost_duration, 4.0, args.cost_episodes, args.log_dir, DOMAIN_ID)
        print(json.dumps(costs), flush=True)
    largest = {}
    for mode in args.modes:
        for executor in args.executors:
            for clock_rate in args.clock_rates:
                kept = [r["robots"] for r in rows if r["executor"] == executor and r["mode"] == mode
                        and r["clock_rate"] == clock_rate and r["policy"] == "adp" and r["keeps_schedule"]]
                key = f"{mode}, {executor}" + (f", /clock {clock_rate:g} Hz" if clock_rate is not None else "")
                largest[key] = max(kept) if kept else 0
                print(f"{key}: largest fleet keeping schedule at real time: {largest[key]}")
    result = {"duration": args.duration, "keep_ratio": KEEP_RATIO, "target_robots": TARGET_ROBOTS,
              "largest_fleet_keeping_schedule": largest, "rows": rows, "costs": costs,
              "meets_target": max(largest.values()) >= TARGET_ROBOTS}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
    sys.exit(0)
