"""Smoke tests of the benchmarks: the runner's --quick --only bellman,decision,decision_bank writes valid JSON (no
timing asserts); bad arguments end before anything starts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_run_all_quick_writes_results_with_the_expected_keys(tmp_path):
    out = tmp_path / "results.json"
    completed = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "run_all.py"), "--quick", "--only", "bellman,decision,decision_bank", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr
    document = json.loads(out.read_text())
    machine = document["machine"]
    for key in ("nproc", "load_average_start", "load_average_end", "python", "numpy", "torch", "date_utc"):
        assert key in machine
    assert document["quick"] is True and document["benchmarks"] == ["bellman", "decision", "decision_bank"]
    bellman, decision = document["results"]["bellman"], document["results"]["decision"]
    assert {"batched", "naive", "speedup", "cross_check", "value_function"} <= bellman.keys()
    assert bellman["batched"]["backups_per_s"] > 0 and bellman["naive"]["backups_per_s"] > 0
    assert bellman["cross_check"]["passed"], bellman["cross_check"]
    assert {"p50_ms", "p99_ms", "decisions", "value_function", "meets_target"} <= decision.keys()
    assert decision["p50_ms"] <= decision["p99_ms"]
    bank = document["results"]["decision_bank"]
    assert "value_net_tradeoff_s.pt, S = 3" in bank["value_function"] and bank["p50_ms"] <= bank["p99_ms"]
    table = (tmp_path / "RESULTS.md").read_text()
    assert "| Quantity | Measured | Target | Met |" in table and "Bellman speed-up" in table


def test_run_all_rejects_an_unknown_benchmark(tmp_path):
    completed = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "run_all.py"), "--only", "nonsense", "--out", str(tmp_path / "r.json")],
        cwd=REPO, capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and "nonsense" in completed.stderr


def test_merge_keeps_the_other_benchmarks_with_their_own_dates():
    sys.path.insert(0, str(REPO / "benchmarks"))
    import run_all

    def document(date: str, results: dict) -> dict:
        facts = {"date_utc": date, "git_commit": date, "load_average_start": [0.0] * 3, "load_average_end": [0.0] * 3}
        return {"machine": dict(facts, nproc=2, platform="p", python="3", numpy="n", scipy="s", torch="t"),
                "quick": False, "benchmarks": list(results), "wall_s": 1.0,
                "benchmark_wall_s": {name: 1.0 for name in results}, "results": results,
                "measured": {name: facts for name in results}}

    old = document("2026-12-15", {"fleet": {"error": "old"}, "filter": {"error": "kept"}})
    old.pop("measured")  # a document from before --merge: its own facts hold for all its benchmarks
    new = document("2026-12-21", {"fleet": {"error": "new"}})
    both = run_all.merged(old, new)
    assert both["results"] == {"filter": {"error": "kept"}, "fleet": {"error": "new"}}
    assert both["measured"]["filter"]["date_utc"] == "2026-12-15"
    assert both["measured"]["fleet"]["date_utc"] == "2026-12-21"
    assert "filter measured 2026-12-15" in run_all.results_markdown(both)


@pytest.mark.parametrize("arguments, message", [(["--pause", "0"], "got 0.0, 1.0, 8, 1"),
                                                (["--fast-dds-profile", "/nonexistent.xml"], "is not a file")])
def test_recorder_pause_rejects_bad_arguments_before_starting_anything(arguments, message):
    completed = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_recorder_pause.py"), *arguments],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and message in completed.stderr, completed.stderr
