"""Flake budget: run graph tests N times in a row, optionally beside a CPU hog, and count per test.

A flaky test is a bug in the product or in the test; this script measures how often each test
fails instead of hoping. Each round is one ``pytest`` process (a fresh interpreter, as in CI)
writing a JUnit XML report; the hog is ``--hog K`` busy-looping processes (K = 1 takes one of the
two cores of the reference machine) that run for the whole campaign. Per round it also lists the
node logs whose node cut its DDS teardown or its acknowledgement wait short (``teardown_cuts``,
README "Stopping").

    .venv/bin/python benchmarks/flake.py --runs 50 --hog 1 tests/test_graph.py tests/test_graph_startup.py
    make flake RUNS=50 HOG=1

Writes ``--out`` (default build/flake.json) after every round: the commit, per test passes /
failures / skips and the first line of each failure, and each round's wall time; a failing
round's whole pytest output stays beside it (``<out>_round_<k>.log``), and so do its tests'
tmp_path directories with the nodes' logs (``<out>_round_<k>_tmp``). The exit code is 1 when
any test failed in any round.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree
from pathlib import Path

from cpu_hog import cpu_hog

REPO = Path(__file__).resolve().parents[1]
DEFAULT_TESTS = ("tests/test_graph.py", "tests/test_graph_startup.py")


def _round(tests: list[str], report: Path, log: Path, temp: Path, extra: list[str]) -> dict[str, tuple[str, str]]:
    """One pytest process, its output in ``log`` and its tmp_path directories under ``temp``;
    {test id: (outcome, first line of the failure)}."""
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={report}",
               f"--basetemp={temp}", *extra, *tests]
    with log.open("w") as output:
        subprocess.run(command, cwd=REPO, stdout=output, stderr=subprocess.STDOUT, check=False)
    outcomes: dict[str, tuple[str, str]] = {}
    if not report.exists():
        return {"<pytest did not write a report>": ("failed", "no JUnit XML")}
    for case in ElementTree.parse(report).getroot().iter("testcase"):
        test_id = f"{case.get('classname')}::{case.get('name')}"
        failure = case.find("failure")
        if failure is None:
            failure = case.find("error")
        if failure is not None:
            outcomes[test_id] = ("failed", (failure.get("message") or "").splitlines()[0][:300] if failure.get("message")
                                 else "")
        elif case.find("skipped") is not None:
            outcomes[test_id] = ("skipped", "")
        else:
            outcomes[test_id] = ("passed", "")
    return outcomes or {"<no test ran>": ("failed", "pytest selected no test: check the paths and --pytest-args")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tests", nargs="*", default=list(DEFAULT_TESTS), help="pytest paths or node ids")
    parser.add_argument("--runs", type=int, default=10, help="rounds (each a fresh pytest process)")
    parser.add_argument("--hog", type=int, default=0, help="busy-looping processes beside the tests")
    parser.add_argument("--pytest-args", default="", help="extra pytest arguments, e.g. '-m \"not faults_long\"'")
    parser.add_argument("--out", type=Path, default=REPO / "build" / "flake.json")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs must be >= 1, got {args.runs}")
    if not 0 <= args.hog <= 64:
        parser.error(f"--hog must lie in [0, 64], got {args.hog}")
    counts: dict[str, dict] = {}
    started = time.monotonic()
    result: dict = {"tests": args.tests, "pytest_args": args.pytest_args, "commit": _commit(), "runs": args.runs,
                    "rounds_done": 0, "hog_processes": args.hog, "cpu_count": os.cpu_count(), "round_wall_s": [],
                    "teardown_cuts": [], "per_test": counts}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with cpu_hog(args.hog):
        for index in range(args.runs):
            round_started = time.monotonic()
            report = args.out.parent / f"flake_round_{os.getpid()}_{index}.xml"
            log = args.out.with_name(f"{args.out.stem}_round_{index + 1}.log")
            # The graph tests keep each node's log in tmp_path; pytest's default keeps only the
            # last three runs' directories, so a failing round's logs were gone three rounds later.
            temp = args.out.with_name(f"{args.out.stem}_round_{index + 1}_tmp")
            outcomes = _round(args.tests, report, log, temp, shlex.split(args.pytest_args))
            report.unlink(missing_ok=True)
            for test_id, (outcome, detail) in outcomes.items():
                entry = counts.setdefault(test_id, {"passed": 0, "failed": 0, "skipped": 0, "failures": []})
                entry[outcome] += 1
                if outcome == "failed":
                    entry["failures"].append(f"round {index + 1}: {detail}")
            failed = sorted(t for t, (o, _d) in outcomes.items() if o == "failed")
            result["teardown_cuts"].append(teardown_cuts(temp))
            if not failed:  # a failing round keeps its pytest output and tmp_path directories next to --out
                log.unlink()
                shutil.rmtree(temp, ignore_errors=True)
            result["rounds_done"] = index + 1
            result["round_wall_s"].append(round(time.monotonic() - round_started, 1))
            _write(args.out, result, started)  # after every round: an interrupted campaign keeps what it measured
            print(f"round {index + 1}/{args.runs}: {len(outcomes) - len(failed)} ok, failed: {failed or 'none'}"
                  + ("" if not failed else f" (output: {log})"), flush=True)
    _write(args.out, result, started)
    for test_id, entry in sorted(counts.items()):
        print(f"{entry['passed']:3d} passed {entry['failed']:3d} failed {entry['skipped']:3d} skipped  {test_id}")
    return 0 if result["all_green"] else 1


def teardown_cuts(directory: Path) -> list[str]:
    """The node logs under ``directory`` (a round's tmp_path directories) whose node cut a step of
    its shutdown short, the DDS teardown or the acknowledgement wait before it
    (nodes.runtime.TEARDOWN_CUT_MESSAGE, ACK_WAIT_CUT_MESSAGE), as paths relative to it: how often
    the Fast DDS blocks of README "Stopping" happened, in passing rounds too."""
    from selftrig_ros.nodes.runtime import ACK_WAIT_CUT_MESSAGE, TEARDOWN_CUT_MESSAGE

    markers = [message.split(" after ")[0] for message in (TEARDOWN_CUT_MESSAGE, ACK_WAIT_CUT_MESSAGE)]
    return sorted(str(log.relative_to(directory)) for log in directory.rglob("*.log")
                  if any(marker in log.read_text(errors="replace") for marker in markers))


def _commit() -> str:
    """The checkout's commit, with "+dirty" when tracked files differ from it (what the counts are of)."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=REPO, capture_output=True).returncode != 0
    return (head.stdout.strip() or "unknown") + ("+dirty" if dirty else "")


def _write(path: Path, result: dict, started: float) -> None:
    result["wall_s"] = round(time.monotonic() - started, 1)
    result["all_green"] = all(entry["failed"] == 0 for entry in result["per_test"].values())
    path.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
