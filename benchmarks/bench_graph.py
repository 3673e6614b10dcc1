"""ROS graph timing (issue 4): schedule keeping vs. real-time factor, and measurement-to-cmd_vel latency.

Each run starts the full graph (reference_generator, plant_sim, particle_filter,
trigger_controller and the recorder) with ``selftrig_ros.launcher.Graph`` for ``--duration`` sim
seconds at one real-time factor, records a bag and reads it back with
``selftrig_ros.bagio.read_bag``.

Schedule keeping: every transmission t_i (selftrig/measurement or selftrig/transmission_lost
stamp) after the first must happen at the instant s_i the controller scheduled after t_{i-1}
(the first selftrig/next_transmission stamp > t_{i-1}); lateness = t_i - s_i, and a
transmission with no schedule in (t_{i-1}, t_i] (the plant's fallback) counts as a miss. The
schedule runs record every contract topic, and ``selftrig_ros.streams.check_streams`` counts,
per topic, the samples in the bag against the sim-time schedule (every grid instant of /clock,
robot/pose and the reference; every transmission's measurement, command, estimate, tau and
schedule). A rate passes when the run exits cleanly, nothing is missed, the max lateness
<= 1 ms sim time and every topic is complete in the bag.
Both plant modes are run: ``lockstep`` (the shipped default: sim time holds at each
transmission until the controller answered, so lateness stays 0 and a slow graph shows as a
lower achieved rate instead) and free-running (``lockstep: false``: sim time never waits, so a
late answer makes a late or unscheduled transmission).

A rate's schedule target is judged on the *achieved* rate (sim seconds per wall second over the
run): lockstep slows sim time when the graph cannot keep up, so the nominal rate overstates it.
Free-running turns a wall latency L into a sim delay L x rate, so it keeps a 1 ms (sim)
schedule only while L < 1 ms / rate: it emulates network delay and is reported, not targeted.

Latency (measurement -> cmd_vel), paired by stamp, measured two ways in the same run:

- publish to publish (the headline): a probe node in this process (:class:`PublishTimeProbe`)
  subscribes to both topics and keeps each sample's DDS source timestamp, the wall time at which
  the plant published the measurement and the controller the command (one machine, one clock).
- arrival to arrival at the recorder: the recorder runs on wall time (use_sim_time false), so a
  message's bag log time is its wall arrival there. This adds the recorder's own wake-up delay
  for each of the two messages (about 1.5 ms at p99 here), so it overstates the tail; earlier
  tables quoted it.

It is measured at real time (the shipped real_time_factor, the headline) and at 40x, where /clock and the pose topics arrive 40 times as often in wall time
and compete for the two cores. The nodes' own /diagnostics latency statistics (decide_wall,
filter_step_wall, the plant's lockstep_answer_wall: mean and max) are read from the same bag.

    .venv/bin/python benchmarks/bench_graph.py [--rates 5 10 20 40] [--latency-rates 1 40] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from rosutil import private_context  # noqa: E402

TARGET_RATE = 10.0
TARGET_LATENESS_NS = 1_000_000  # 1 ms sim time
TARGET_LATENCY_P99_MS = 5.0
DOMAIN_ID = 151  # apart from the test suite's domains (tests run beside benchmarks)
RECORDED = ("selftrig/measurement", "selftrig/transmission_lost", "selftrig/next_transmission", "cmd_vel",
            "/diagnostics")


class PublishTimeProbe:
    """Source timestamps [ns, wall] of selftrig/measurement and cmd_vel samples, by stamp.

    A node on its own rclpy Context, spun in a thread while the graph runs::

        with PublishTimeProbe(domain_id=91) as probe:
            run_graph(...)
        latency_ms = probe.latency_ms()
    """

    TOPICS = ("selftrig/measurement", "cmd_vel")

    def __init__(self, *, domain_id: int) -> None:
        self._domain_id = domain_id
        self.published: dict[str, dict[int, int]] = {topic: {} for topic in self.TOPICS}
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="publish-time-probe", daemon=True)

    def __enter__(self) -> "PublishTimeProbe":
        self._thread.start()
        if not self._ready.wait(30.0):
            raise RuntimeError("the publish-time probe did not start within 30 s")
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(timeout=30.0)

    def _spin(self) -> None:
        from geometry_msgs.msg import TwistStamped, Vector3Stamped
        from rclpy.executors import SingleThreadedExecutor

        from selftrig_ros.nodes.messages import stamp_ns, topic_qos

        with private_context(self._domain_id) as context:
            import rclpy

            node = rclpy.create_node("latency_probe", context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            for topic, message_type in zip(self.TOPICS, (Vector3Stamped, TwistStamped)):
                store = self.published[topic]
                node.create_subscription(
                    message_type, topic,
                    lambda msg, info, store=store: store.setdefault(stamp_ns(msg.header.stamp),
                                                                    info["source_timestamp"]),
                    topic_qos(topic, depth=100))
            self._ready.set()
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.05)
            executor.shutdown()
            node.destroy_node()

    def latency_ms(self) -> np.ndarray:
        """Command publish - measurement publish [ms] of every stamp with both samples."""
        measured, commanded = (self.published[topic] for topic in self.TOPICS)
        return np.array([(commanded[s] - measured[s]) / 1e6 for s in sorted(measured) if s in commanded])


def controller_policy() -> tuple[str, str]:
    """(policy, why): adp with models/value_net.pt, tau_max without it."""
    from selftrig_ros.core.paths import default_models_dir

    path = default_models_dir() / "value_net.pt"
    if path.exists():
        return "adp", f"adp ({path.name} present)"
    return "tau_max", "tau_max (models/value_net.pt missing)"


def analyse_bag(bag: Path, duration: float) -> tuple[dict, np.ndarray]:
    """Schedule keeping, achieved rate, latency and node diagnostics from one recorded bag.

    The recorder runs on wall time (use_sim_time false), so a message's log time is its wall
    arrival at the recorder, while its stamp is sim time.
    """
    from selftrig_ros.bagio import read_bag
    from selftrig_ros.nodes.messages import NS_PER_S, stamp_ns

    transmissions, schedules = [], []
    arrivals: dict[str, dict[int, int]] = {"selftrig/measurement": {}, "cmd_vel": {}}
    diagnostics: dict[str, dict[str, str]] = {}
    for entry in read_bag(bag, topics=["/" + topic.lstrip("/") for topic in RECORDED]):
        topic = entry.topic.lstrip("/")  # the bag stores fully qualified names
        if topic == "selftrig/next_transmission":
            schedules.append(stamp_ns(entry.message.stamp))
        elif topic == "diagnostics":
            for status in entry.message.status:
                diagnostics[status.name] = {kv.key: kv.value for kv in status.values}
        else:
            stamp = stamp_ns(entry.message.header.stamp)
            if topic in ("selftrig/measurement", "selftrig/transmission_lost"):
                transmissions.append(stamp)
            if topic in arrivals:
                arrivals[topic].setdefault(stamp, entry.log_time_ns)
    transmissions = np.unique(transmissions)
    schedules = np.unique([s for s in schedules if 0 < s <= duration * NS_PER_S])
    lateness, unscheduled = [], 0
    for previous, current in zip(transmissions[:-1], transmissions[1:]):
        index = np.searchsorted(schedules, previous, side="right")  # first schedule after t_{i-1}
        if index == schedules.size or schedules[index] > current:
            unscheduled += 1
        else:
            lateness.append(int(current - schedules[index]))
    measured, commanded = arrivals["selftrig/measurement"], arrivals["cmd_vel"]
    latency = np.array([(commanded[s] - measured[s]) / 1e6 for s in sorted(measured) if s in commanded])
    record = {"transmissions": int(transmissions.size), "unscheduled_transmissions": unscheduled,
              "max_lateness_ms": max(lateness, default=0) / 1e6,
              "late_over_1ms": int(sum(late > TARGET_LATENESS_NS for late in lateness)),
              "latency_samples": int(latency.size), "node_latency": node_latency_stats(diagnostics)}
    if len(measured) >= 2:
        stamps = sorted(measured)
        record["achieved_real_time_factor"] = (stamps[-1] - stamps[0]) / (measured[stamps[-1]] - measured[stamps[0]])
    if latency.size:
        record.update(latency_p50_ms=float(np.median(latency)), latency_p99_ms=float(np.percentile(latency, 99)),
                      latency_max_ms=float(latency.max()))
    return record, latency


def node_latency_stats(diagnostics: dict[str, dict[str, str]]) -> dict:
    """latency/<name>/{count,mean_s,max_s} of every node's last /diagnostics message."""
    stats = {}
    for node, values in diagnostics.items():
        for key, value in values.items():
            if key.startswith("latency/") and key.rsplit("/", 1)[1] in ("count", "mean_s", "max_s"):
                stats[f"{node.lstrip('/')}:{key[len('latency/'):]}"] = float(value)
    return stats


def run_once(rate: float, lockstep: bool, duration: float, policy: str, workdir: Path,
             label: str = "", realtime_priority: int = 0,
             streams: bool = False) -> tuple[dict, dict[str, np.ndarray]]:
    """One recorded graph run; (record, latencies [ms] publish to publish and at the recorder).

    With ``streams`` the recorder takes every contract topic and the record says, per topic,
    whether the bag is complete (the latency runs record only what they measure).
    """
    from selftrig_ros.streams import check_streams

    from selftrig_ros.launcher import GRAPH_NODES, run_graph

    tag = f"{label}rate{rate:g}_{'lockstep' if lockstep else 'free'}_rt{realtime_priority}"  # no bag is overwritten
    bag = workdir / f"bag_{tag}"
    overrides = {
        "plant_sim": {"duration": duration, "real_time_factor": float(rate), "lockstep": lockstep},
        "trigger_controller": {"policy": policy},
        "recorder": {"bag_path": str(bag), "use_sim_time": False,
                     **({} if streams else {"topics": list(RECORDED)})},
    }
    with PublishTimeProbe(domain_id=DOMAIN_ID) as probe:
        result = run_graph(domain_id=DOMAIN_ID, log_dir=workdir / f"logs_{tag}", overrides=overrides,
                           nodes=("recorder",) + GRAPH_NODES, timeout=90.0 + 3.0 * duration / rate,
                           realtime_priority=realtime_priority)
    record = {"real_time_factor": rate, "lockstep": lockstep, "exit_ok": result.ok, "problems": result.problems,
              "wall_s": result.wall_seconds}
    arrival_latency = np.empty(0)
    try:
        analysis, arrival_latency = analyse_bag(bag, duration)
        record.update(analysis)
        if streams:
            check = check_streams(bag, duration=duration)
            record["streams"] = {topic: {"expected": r.expected, "recorded": r.recorded, "repeated": r.repeated}
                                 for topic, r in check.reports.items()}
            record["incomplete_topics"] = [r.describe() for r in check.reports.values() if not r.complete]
    except Exception as exc:  # a broken run leaves no readable bag: report it, do not abort the suite
        record["bag_error"] = f"{type(exc).__name__}: {exc}"
    record["kept_schedule"] = bool(result.ok and "bag_error" not in record and record["transmissions"] > 1
                                   and record["unscheduled_transmissions"] == 0 and record["late_over_1ms"] == 0
                                   and not record.get("incomplete_topics"))
    return record, {"publish": probe.latency_ms(), "recorder_arrival": arrival_latency}


def percentiles(latency: np.ndarray) -> dict:
    if not latency.size:
        return {"samples": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    return {"samples": int(latency.size), "p50_ms": float(np.median(latency)),
            "p99_ms": float(np.percentile(latency, 99)), "max_ms": float(latency.max())}


def latency_summary(rate: float, duration: float, record: dict, latencies: dict[str, np.ndarray],
                    realtime_priority: int = 0) -> dict:
    """Percentiles of one lockstep latency run, publish to publish (the target) and at the recorder."""
    summary = {"real_time_factor": rate, "lockstep": True, "duration_sim_s": duration,
               "realtime_priority": realtime_priority,
               **percentiles(latencies["publish"]),
               "recorder_arrival": percentiles(latencies["recorder_arrival"]),
               "achieved_real_time_factor": record.get("achieved_real_time_factor"),
               "node_latency": record.get("node_latency", {}), "exit_ok": record["exit_ok"],
               "target_p99_ms": TARGET_LATENCY_P99_MS}
    summary["meets_target"] = bool(summary["samples"] and summary["p99_ms"] <= TARGET_LATENCY_P99_MS)
    return summary


def realtime_refusal(priority: int) -> str | None:
    """Why the graph cannot run its path nodes at SCHED_FIFO ``priority`` here (None: it can)."""
    from selftrig_ros.launcher import LaunchError, check_realtime

    try:
        check_realtime(priority)
    except LaunchError as exc:
        return str(exc)
    return None


def run(rates: list[float], duration: float, latency_duration: float, latency_rates: list[float],
        realtime_priority: int) -> dict:
    policy, policy_note = controller_policy()
    with tempfile.TemporaryDirectory(prefix="bench_graph_") as workdir:
        workdir = Path(workdir)
        runs = []
        for lockstep in (True, False):
            for rate in rates:
                runs.append(run_once(rate, lockstep, duration, policy, workdir, streams=True)[0])
                print(f"  graph rate {rate:g}x lockstep={lockstep}: kept={runs[-1]['kept_schedule']} "
                      f"max lateness {runs[-1].get('max_lateness_ms')} ms, "
                      f"unscheduled {runs[-1].get('unscheduled_transmissions')}, "
                      f"incomplete {runs[-1].get('incomplete_topics')}", flush=True)
        latency_cases = [(rate, 0) for rate in latency_rates]
        refusal = realtime_refusal(realtime_priority) if realtime_priority else "not requested"
        if refusal is None:  # the path nodes under SCHED_FIFO, at the headline rate
            latency_cases.insert(1, (latency_rates[0], realtime_priority))
        latencies = []
        for rate, priority in latency_cases:
            record, latency = run_once(rate, True, latency_duration, policy, workdir, label="latency_",
                                       realtime_priority=priority)
            latencies.append(latency_summary(rate, latency_duration, record, latency, priority))
            arrival = latencies[-1]["recorder_arrival"]
            print(f"  latency at {rate:g}x, realtime priority {priority}: p50 {latencies[-1]['p50_ms']} ms, "
                  f"p99 {latencies[-1]['p99_ms']} ms ({latencies[-1]['samples']} samples); at the recorder "
                  f"p50 {arrival['p50_ms']} ms, p99 {arrival['p99_ms']} ms", flush=True)
    highest, achieved = {}, {}
    for lockstep in (True, False):
        passing = [r for r in runs if r["lockstep"] == lockstep and r["kept_schedule"]]
        mode = "lockstep" if lockstep else "free_running"
        highest[mode] = max((r["real_time_factor"] for r in passing), default=0.0)
        achieved[mode] = max((r.get("achieved_real_time_factor", 0.0) for r in passing), default=0.0)
    return {
        "benchmark": "ROS graph: schedule keeping per real-time factor; measurement-to-cmd_vel latency",
        "policy": policy_note,
        "duration_sim_s": duration,
        "runs": runs,
        "highest_rate_kept_schedule": highest,
        "highest_achieved_rate_kept_schedule": achieved,
        "target_rate": TARGET_RATE,
        "meets_rate_target": {mode: rate >= TARGET_RATE for mode, rate in achieved.items()},
        "latency_runs": latencies,
        # The headline: the slowest rate run, real time by default (what a robot would see).
        "latency": latencies[0],
        "realtime_refusal": refusal,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[5.0, 10.0, 20.0, 40.0])
    parser.add_argument("--duration", type=float, default=12.0, help="sim seconds per rate run")
    parser.add_argument("--latency-duration", type=float, default=240.0, help="sim seconds of each latency run")
    parser.add_argument("--latency-rates", type=float, nargs="+", default=[1.0, 40.0],
                        help="real-time factors of the latency runs; the slowest is the headline (default: "
                             "real time, as shipped, and 40x as a stress run)")
    parser.add_argument("--realtime-priority", type=int, default=50,
                        help="also run the headline latency case with particle_filter and trigger_controller "
                             "under SCHED_FIFO at this priority, when permitted (0: skip)")
    parser.add_argument("--out", type=Path, default=None, help="JSON output (default: print only)")
    args = parser.parse_args(argv)
    if min(args.rates + args.latency_rates) <= 0 or args.duration <= 0 or args.latency_duration <= 0:
        parser.error("rates and durations must be > 0")
    if not 0 <= args.realtime_priority <= 99:
        parser.error(f"--realtime-priority must lie in [0, 99], got {args.realtime_priority}")
    result = run(sorted(args.rates), args.duration, args.latency_duration, sorted(args.latency_rates),
                 args.realtime_priority)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    latency = result["latency"]
    print(f"graph: highest rate keeping schedule {result['highest_rate_kept_schedule']}; "
          f"measurement->cmd_vel p50 {latency['p50_ms']} ms, p99 {latency['p99_ms']} ms ({latency['samples']} samples)")
    return result


if __name__ == "__main__":
    main()
