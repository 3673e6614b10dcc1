"""Smoke test of the benchmark runner: --quick --only bellman,decision,decision_bank writes valid JSON (no timing asserts)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
    assert "value_net_tradeoff_s.pt, S = 0.05" in bank["value_function"] and bank["p50_ms"] <= bank["p99_ms"]
    table = (tmp_path / "RESULTS.md").read_text()
    assert "| Quantity | Measured | Target | Met |" in table and "Bellman speed-up" in table


def test_run_all_rejects_an_unknown_benchmark(tmp_path):
    completed = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "run_all.py"), "--only", "nonsense", "--out", str(tmp_path / "r.json")],
        cwd=REPO, capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and "nonsense" in completed.stderr
