"""The measuring tools of the flake budget: benchmarks/flake.py and benchmarks/clean_clones.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_flake_counts_per_test_and_keeps_the_output_and_logs_of_a_failing_round(tmp_path):
    tests = tmp_path / "test_sample.py"
    from selftrig_ros.nodes.runtime import ACK_WAIT_CUT_MESSAGE, TEARDOWN_CUT_MESSAGE

    tests.write_text("def test_passes(tmp_path):\n    (tmp_path / 'node.log').write_text('passing')\n"
                     f"    (tmp_path / 'cut.log').write_text({TEARDOWN_CUT_MESSAGE + ': Success'!r})\n"
                     f"    (tmp_path / 'ack.log').write_text({ACK_WAIT_CUT_MESSAGE + ': Success'!r})\n\n\n"
                     "def test_fails(tmp_path):\n    (tmp_path / 'node.log').write_text('the node said')\n"
                     "    assert 1 == 2, 'the reason'\n")
    out = tmp_path / "flake.json"
    completed = subprocess.run([sys.executable, str(REPO / "benchmarks" / "flake.py"), "--runs", "2", "--out", str(out),
                                str(tests)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert completed.returncode == 1, completed.stdout + completed.stderr
    report = json.loads(out.read_text())
    assert report["rounds_done"] == 2 and len(report["round_wall_s"]) == 2 and not report["all_green"]
    counts = {test_id.rsplit("::", 1)[1]: entry for test_id, entry in report["per_test"].items()}
    assert (counts["test_passes"]["passed"], counts["test_fails"]["failed"]) == (2, 2)
    assert "the reason" in counts["test_fails"]["failures"][0]
    assert "the reason" in (tmp_path / "flake_round_1.log").read_text()
    # Each round lists the node logs that report a cut DDS teardown (nodes.runtime.NativeExitTimer).
    assert [[path.rsplit("/", 1)[1] for path in cuts] for cuts in report["teardown_cuts"]] == [["ack.log", "cut.log"]] * 2
    # The failing rounds keep their tests' tmp_path directories (the graph tests' node logs live there).
    kept = sorted(path.read_text() for path in (tmp_path / "flake_round_2_tmp").rglob("node.log"))
    assert kept == ["passing", "the node said"], kept


def test_clean_clones_reads_the_pytest_summary_and_refuses_a_bad_run_count(tmp_path):
    sys.path.insert(0, str(REPO / "benchmarks"))
    import clean_clones

    log = tmp_path / "run.log"
    log.write_text("collected 3 items\n...\n========== 2 passed, 1 failed in 3.10s ==========\nmake: *** [test] Error 1\n")
    assert clean_clones._summary(log) == "2 passed, 1 failed in 3.10s"
    completed = subprocess.run([sys.executable, str(REPO / "benchmarks" / "clean_clones.py"), "--runs", "0"],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and "--runs must lie in [1, 100], got 0" in completed.stderr
