"""A paused recorder: does the bag still hold every sample, and does the loop keep its schedule?

The recorder of a 30 s `tau_max` run at 10x (lockstep) is stopped with SIGSTOP ``--at`` wall
seconds after sim time starts, for ``--pause`` seconds, then continued; per run the bag is
checked against the schedule (selftrig_ros.streams.check_streams) and the plant's log for
lockstep timeouts. ``tests/test_faults_recorder.py`` runs the 1.5 s case once; this repeats it,
longer, beside ``--hog`` busy-looping processes. Without options every node takes its shipped
Fast DDS profile (nodes.dds_profile: the recorder over UDP only, a 100 ms writer heartbeat);
``--fast-dds-profile FILE`` gives every node FILE instead, and the nodes then leave their own
alone (``src/selftrig_ros/config/fastdds/graph.xml`` puts the recorder back on shared memory;
an empty profile is Fast DDS's defaults): the rows of README "Stopping".

    .venv/bin/python benchmarks/bench_recorder_pause.py --pause 3 --runs 8 [--hog 1] [--out FILE]

Writes ``--out`` (default build/recorder_pause.json) after every run; a failing run keeps its
bag and logs under ``--work``. ROS domain 160 (apart from the tests' and the other benchmarks').
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from cpu_hog import cpu_hog

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 160
DURATION_S = 30.0
RATE = 10.0


def _one_run(index: int, work: Path, pause: float, at: float) -> dict:
    from selftrig_ros.launcher import GRAPH_NODES, Graph, run_overrides
    from selftrig_ros.streams import check_streams

    run_dir = work / f"run_{index}"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    bag = run_dir / "bag"
    graph = Graph(domain_id=DOMAIN_ID, log_dir=run_dir / "logs", nodes=("recorder",) + GRAPH_NODES,
                  overrides=run_overrides(duration=DURATION_S, real_time_factor=RATE, policy="tau_max", record=bag))
    try:
        graph.start()
        recorder = graph.processes["recorder"].process
        deadline = time.monotonic() + 60.0
        while "starting sim time" not in graph.processes["plant_sim"].log_tail():
            if time.monotonic() > deadline:
                raise RuntimeError(f"run {index}: the graph did not start within 60 s (logs: {run_dir / 'logs'})")
            time.sleep(0.05)
        time.sleep(at)
        os.kill(recorder.pid, signal.SIGSTOP)
        time.sleep(pause)
        os.kill(recorder.pid, signal.SIGCONT)
        result = graph.wait(timeout=180.0)
    finally:
        graph.stop()
    check = check_streams(bag, duration=DURATION_S)
    timeouts = (run_dir / "logs" / "plant_sim.log").read_text().count("lockstep wait for the answer timed out")
    kept = bool(result.ok and check.complete and not check.unscheduled)
    row = {"run": index, "kept": kept, "graph_ok": bool(result.ok), "complete": bool(check.complete),
           "unscheduled": len(check.unscheduled), "lockstep_timeouts": timeouts}
    if kept:
        shutil.rmtree(run_dir)
    else:
        row["streams"] = check.describe()
        row["kept_in"] = str(run_dir)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pause", type=float, default=3.0, help="wall seconds the recorder is stopped")
    parser.add_argument("--at", type=float, default=1.0, help="wall seconds after the start of sim time")
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--hog", type=int, default=1, help="busy-looping processes beside the graph")
    parser.add_argument("--fast-dds-profile", type=Path, default=None, help="Fast DDS profiles file for every node")
    parser.add_argument("--out", type=Path, default=REPO / "build" / "recorder_pause.json")
    parser.add_argument("--work", type=Path, default=REPO / "build" / "recorder_pause")
    args = parser.parse_args(argv)
    if not (0 < args.pause <= 60 and 0 <= args.at <= 2.0 and 1 <= args.runs <= 1000 and 0 <= args.hog <= 64):
        parser.error(f"need 0 < --pause <= 60, 0 <= --at <= 2 (the run lasts 3 s of wall time at 10x), "
                     f"1 <= --runs <= 1000, 0 <= --hog <= 64; got {args.pause}, {args.at}, {args.runs}, {args.hog}")
    if args.fast_dds_profile is not None:
        if not args.fast_dds_profile.is_file():
            parser.error(f"--fast-dds-profile {str(args.fast_dds_profile)!r} is not a file")
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(args.fast_dds_profile.resolve())
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    result: dict = {"pause_s": args.pause, "at_s": args.at, "hog_processes": args.hog, "rate": RATE,
                    "fast_dds_profile": str(args.fast_dds_profile) if args.fast_dds_profile else None, "rows": []}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with cpu_hog(args.hog):
        for index in range(args.runs):
            row = _one_run(index, args.work, args.pause, args.at)
            result["rows"].append(row)
            result["kept"] = sum(r["kept"] for r in result["rows"])
            args.out.write_text(json.dumps(result, indent=2) + "\n")
            print(json.dumps({k: v for k, v in row.items() if k != "streams"}), flush=True)
    print(f"kept every sample and the schedule in {result['kept']} of {len(result['rows'])} runs")
    return 0 if result["kept"] == len(result["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
