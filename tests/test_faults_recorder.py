"""Fault injection: the recorder under load and interruption.

A paced publisher in this process sends PoseStamped, TwistStamped and Vector3Stamped round-robin
(value = per-topic index) to the installed ``recorder`` executable.
- Load: at 2 kHz aggregate the bag must hold exactly as many messages per topic as were
  published, with the values in order (long test: 60 s; fast test: 3 s).
- Interruption: SIGINT or SIGTERM while messages are still arriving: exit 0, the bag opens with
  the independent MCAP reader (summary and messages), and each topic holds a gap-free prefix
  0, 1, ..., k-1 of what was published (only the tail after the signal may be missing).
- An existing bag is never overwritten: a second recorder on the same path exits 1 and leaves
  every byte as it was.
Long test (faults_long): figure benchmarks/faults/recorder_load.png.
"""

from __future__ import annotations

import hashlib
import signal
import subprocess
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

import faultutil  # noqa: E402
from rosutil import executable, private_context, ros_env, wait_for  # noqa: E402

pytestmark = pytest.mark.graph

DOMAIN_ID = 79
RATE_HZ = 2000.0
TOPICS = ("robot/pose", "cmd_vel", "selftrig/measurement")
GETTERS = {"/robot/pose": lambda m: m.pose.position.x, "/cmd_vel": lambda m: m.twist.linear.x,
           "/selftrig/measurement": lambda m: m.vector.x}


def _start_recorder(bag: Path, log: Path) -> subprocess.Popen:
    command = [str(executable("recorder")), "--ros-args", "-p", f"bag_path:={bag}", "-p", "use_sim_time:=false",
               "-p", f"topics:=[{','.join(TOPICS)}]"]
    with open(log, "wb") as out:
        return subprocess.Popen(command, env=ros_env(DOMAIN_ID), stdout=out, stderr=subprocess.STDOUT)


def record(workdir: Path, seconds: float, stop_signal: signal.Signals, signal_after: float | None = None) -> dict:
    """Publish at RATE_HZ for ``seconds``; stop the recorder with ``stop_signal``.

    ``signal_after`` None: wait until the recorder reports every message, then signal (load).
    Otherwise signal ``signal_after`` s into the stream and keep publishing to the end
    (interruption mid-write).
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from selftrig_ros.bagio import bag_topics, read_bag
    from selftrig_ros.nodes.messages import contract_class

    bag = workdir / "bag"
    recorder = _start_recorder(bag, workdir / "recorder.log")
    published = {"/" + t: 0 for t in TOPICS}
    counts: dict[str, int] = {}

    def on_diagnostics(array):
        for status in array.status:
            if status.name == "/recorder":
                counts.update({"/" + kv.key.split("/", 1)[1]: int(kv.value) for kv in status.values
                               if kv.key.startswith("received/")})
    try:
        with private_context(DOMAIN_ID) as ctx:
            node = rclpy.create_node("load_publisher", context=ctx)
            node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
            publishers = [node.create_publisher(contract_class(t), t, 1000) for t in TOPICS]
            wait_for(lambda: all(p.get_subscription_count() for p in publishers), 30, step=spin,
                     what="the recorder's subscriptions")
            total = int(RATE_HZ * seconds)
            signalled_at = None
            start = time.perf_counter()
            messages = [faultutil.valid_message(t, 0) for t in TOPICS]
            for index in range(total):
                topic = index % len(TOPICS)
                message = messages[topic]
                faultutil.set_float(message, float(index // len(TOPICS)))
                publishers[topic].publish(message)
                published["/" + TOPICS[topic]] += 1
                if signal_after is not None and signalled_at is None and index >= RATE_HZ * signal_after:
                    recorder.send_signal(stop_signal)
                    signalled_at = index + 1
                due = start + (index + 1) / RATE_HZ
                while time.perf_counter() < due:
                    pass
            achieved = total / (time.perf_counter() - start)
            if signal_after is None:
                wait_for(lambda: counts == published, 60, step=spin, what="the recorder to report every message")
                recorder.send_signal(stop_signal)
            executor.shutdown()
            node.destroy_node()
        code = recorder.wait(timeout=60)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    log = (workdir / "recorder.log").read_text(errors="replace")
    topics = bag_topics(bag)  # needs the MCAP summary: the bag was closed properly
    values: dict[str, list[float]] = {t: [] for t in published}
    for item in read_bag(bag):
        values[item.topic].append(GETTERS[item.topic](item.message))
    return {"signal": stop_signal.name, "mid_write": signal_after is not None, "seconds": seconds,
            "published_rate_hz": round(achieved, 1), "exit_code": code, "traceback": "Traceback" in log,
            "published": published, "written": {t: len(v) for t, v in values.items()},
            "gap_free_prefix": all(v == [float(i) for i in range(len(v))] for v in values.values()),
            "bag_topics": sorted(topics), "signalled_after_messages": signalled_at}


def _check(result: dict) -> None:
    assert result["exit_code"] == 0 and not result["traceback"], result
    assert result["bag_topics"] == sorted(GETTERS), result
    assert result["gap_free_prefix"], result
    if not result["mid_write"]:
        assert result["written"] == result["published"], result
    else:
        assert all(result["written"][t] <= result["published"][t] for t in GETTERS), result
        assert sum(result["written"].values()) > 0


def _digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def _assert_never_overwritten(bag: Path, workdir: Path) -> None:
    before = _digest(bag)
    process = _start_recorder(bag, workdir / "second.log")
    assert process.wait(timeout=60) == 1
    assert "refusing to overwrite" in (workdir / "second.log").read_text()
    assert _digest(bag) == before


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_interrupted_mid_write_leaves_a_readable_bag(tmp_path, stop_signal):
    result = record(tmp_path, seconds=2.0, stop_signal=stop_signal, signal_after=1.0)
    _check(result)
    _assert_never_overwritten(tmp_path / "bag", tmp_path)


def test_recorder_keeps_every_message_at_2_khz(tmp_path):
    result = record(tmp_path, seconds=3.0, stop_signal=signal.SIGINT)
    _check(result)


@pytest.mark.faults_long
def test_recorder_load_and_interruption_campaign(tmp_path):
    import numpy as np

    runs = []
    for name, kwargs in (("load 60 s, SIGINT after", dict(seconds=60.0, stop_signal=signal.SIGINT)),
                         ("SIGINT mid-write", dict(seconds=10.0, stop_signal=signal.SIGINT, signal_after=5.0)),
                         ("SIGTERM mid-write", dict(seconds=10.0, stop_signal=signal.SIGTERM, signal_after=5.0))):
        workdir = tmp_path / f"run_{len(runs)}"
        workdir.mkdir()
        result = record(workdir, **kwargs)
        _assert_never_overwritten(workdir / "bag", workdir)
        runs.append({"name": name, **result, "overwrite_refused": True})
    faultutil.write_results(faultutil.CAMPAIGN_DIR, "recorder_load", {"runs": runs, "target_rate_hz": RATE_HZ})

    def draw(ax):
        x = np.arange(len(runs))
        published = [sum(r["published"].values()) for r in runs]
        written = [sum(r["written"].values()) for r in runs]
        ax.bar(x - 0.2, published, 0.4, label="published")
        ax.bar(x + 0.2, written, 0.4, label="in the bag (independent reader)")
        for k, run in enumerate(runs):
            ax.annotate(f"lost {published[k] - written[k]}\nexit {run['exit_code']}", (x[k], max(published[k], 1)),
                        ha="center", va="bottom", fontsize=8)
        ax.set_xticks(x, [r["name"] for r in runs])
        ax.set_ylabel("messages (3 topics)")
        ax.set_title(f"recorder at {RATE_HZ:.0f} msg/s aggregate", fontsize=9)
        ax.legend(fontsize=8, loc="lower right")

    faultutil.figure(faultutil.CAMPAIGN_DIR / "recorder_load.png", draw)
    for run in runs:
        _check(run)


def test_a_stalled_recorder_loses_nothing_of_the_graph(tmp_path):
    """The recorder frozen (SIGSTOP) for 1.5 s mid-run at 10x, then resumed: every stream is
    complete in the bag (with a reader queue of 1000 this lost 675 of 6001 /clock samples, the
    fastest stream, and the command of the last transmission at the end of the run; over shared
    memory, whole streams from the pause on in about 1 of 15 runs, docs/faults.md), and the
    schedule is kept."""
    import os

    from selftrig_ros.launcher import GRAPH_NODES, Graph, run_overrides
    from selftrig_ros.streams import check_streams

    nodes = ("recorder",) + GRAPH_NODES
    for name in nodes:
        executable(name)
    bag = tmp_path / "bag"
    graph = Graph(domain_id=DOMAIN_ID + 40, log_dir=tmp_path / "logs", nodes=nodes,
                  overrides=run_overrides(duration=30.0, real_time_factor=10.0, policy="tau_max", record=bag))
    try:
        graph.start()
        recorder = graph.processes["recorder"].process
        wait_for(lambda: "starting sim time" in graph.processes["plant_sim"].log_tail(), 60.0,
                 step=lambda: time.sleep(0.05), what="the start of the run")
        # Over UDP only (nodes.dds_profile): no shared-memory segment or port of Fast DDS mapped.
        maps = Path(f"/proc/{recorder.pid}/maps").read_text()
        assert "/dev/shm/fastrtps_" not in maps, [line for line in maps.splitlines() if "/dev/shm/" in line]
        time.sleep(1.0)  # 10 s into the 30 s of sim time (a wall-time fault, placed by wall time)
        os.kill(recorder.pid, signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(recorder.pid, signal.SIGCONT)
        result = graph.wait(timeout=120.0)
    finally:
        graph.stop()
    assert result.ok, result.problems
    check = check_streams(bag, duration=30.0)
    assert check.complete and not check.unscheduled, check.describe()
