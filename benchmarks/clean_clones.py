"""Clean-clone CI runs in a row: clone the checkout's HEAD afresh, run ``bash .ci/run``, count.

What CI does on every landing, N times: each run is a new ``git clone`` of HEAD next to this
checkout (so that ``../shared`` resolves as it does in CI), whose ``.ci/run`` installs everything
itself (``make setup``) and runs ``make test``. A run counts as green only with exit code 0.

    .venv/bin/python benchmarks/clean_clones.py --runs 10
    make clean-clones RUNS=10

Writes ``--out`` (default build/clean_clones.json) after every run: the commit, per run the exit
code, wall seconds and pytest's summary line; a failing run's whole output stays beside it
(``<out>_run_<k>.log``). The clone is removed after each run. Exit code 1 when any run failed.
Graph tests use fixed ROS_DOMAIN_IDs: run nothing else with DDS on the machine meanwhile.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _summary(log: Path) -> str:
    """pytest's last summary line (``=== 594 passed in 536.20s ===``), or the log's last line."""
    lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    for line in reversed(lines):
        if line.startswith("=") and (" passed" in line or " failed" in line or " error" in line):
            return line.strip("= ")
    return lines[-1] if lines else "(no output)"


def _run(index: int, commit: str, out: Path) -> dict:
    clone = REPO.parent / f"{REPO.name}_clean_clone"
    shutil.rmtree(clone, ignore_errors=True)
    log = out.with_name(f"{out.stem}_run_{index}.log")
    started = time.monotonic()
    with log.open("w") as output:
        cloned = subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], stdout=output, stderr=subprocess.STDOUT)
        code = cloned.returncode
        if code == 0:
            subprocess.run(["git", "checkout", "-q", commit], cwd=clone, stdout=output, stderr=subprocess.STDOUT,
                           check=True)
            code = subprocess.run(["bash", ".ci/run"], cwd=clone, stdout=output, stderr=subprocess.STDOUT).returncode
    wall = time.monotonic() - started
    shutil.rmtree(clone, ignore_errors=True)
    entry = {"run": index, "exit_code": code, "wall_s": round(wall, 1), "summary": _summary(log)}
    if code == 0:
        log.unlink()
    else:
        entry["log"] = str(log)
    return entry


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1, help="clean-clone CI runs in a row")
    parser.add_argument("--out", type=Path, default=REPO / "build" / "clean_clones.json")
    args = parser.parse_args(argv)
    if not 1 <= args.runs <= 100:
        parser.error(f"--runs must lie in [1, 100], got {args.runs}")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True)
    commit = head.stdout.strip()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result: dict = {"commit": commit, "runs": args.runs, "results": []}
    for index in range(1, args.runs + 1):
        entry = _run(index, commit, args.out)
        result["results"].append(entry)
        result["all_green"] = all(r["exit_code"] == 0 for r in result["results"])
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"run {index}/{args.runs}: exit {entry['exit_code']} in {entry['wall_s']:.0f} s: {entry['summary']}",
              flush=True)
    return 0 if result["all_green"] else 1


if __name__ == "__main__":
    sys.exit(main())
