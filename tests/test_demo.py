"""`selftrig demo` end to end: graph + recorder -> bag -> independent reader -> report, checked
against the core simulator's Monte-Carlo distribution of the same policy."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from rosutil import REPO, ros_env
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.evaluation.monte_carlo import summarise
from selftrig_ros.core.policies import make_policy
from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode
from selftrig_ros.core.stability.taumax import make_tau_max
from selftrig_ros.core.models import load_value_network

pytestmark = pytest.mark.graph
DOMAIN_ID = 39


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    done = subprocess.run([sys.executable, "-m", "selftrig_ros.cli", "demo", "--out", str(out), "--rate", "10",
                           "--domain-id", str(DOMAIN_ID)], capture_output=True, text=True, timeout=300,
                          env=ros_env(DOMAIN_ID), cwd=REPO)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (run_dir,) = out.iterdir()
    return run_dir, json.loads((run_dir / "summary.json").read_text())


def test_demo_writes_bag_report_plots_and_summary(demo_run):
    run_dir, summary = demo_run
    assert summary["policy"] == "adp"
    for name in ("report.json", "triggering.png", "bag/metadata.yaml"):
        assert (run_dir / name).stat().st_size > 0
    assert {p.rsplit("/", 1)[-1] for p in summary["figures"]} >= {"fig3_value.png", "fig4_triggering.png", "filter_estimate.png"}
    assert "storage_identifier: mcap" in (run_dir / "bag" / "metadata.yaml").read_text()


def test_independent_reader_sees_every_transmission_the_report_counts(demo_run):
    run_dir, summary = demo_run
    (mcap_file,) = (run_dir / "bag").glob("*.mcap")
    with mcap_file.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                  for _, _, _, m in reader.iter_decoded_messages(topics=["/selftrig/measurement"])]
    assert len(stamps) == summary["transmissions"] >= 10
    assert stamps[0] == 0.0 and np.all(np.diff(stamps) > 0)


def test_recorded_cost_lies_in_the_simulators_monte_carlo_band(demo_run):
    """One graph run is one draw of the same random closed loop the simulator samples: its
    realized cost must fall inside the simulator's 99% prediction band of a single episode."""
    _, summary = demo_run
    problem = ProblemConfig()
    tau_max = make_tau_max("lmi", problem)
    value, _ = load_value_network(REPO / "models" / "value_net.pt", problem, tau_max)
    policy = make_policy("adp", problem=problem, tau_max=tau_max, value_fn=value.predict)
    costs = [simulate_episode(problem=problem, policy=policy, config=EpisodeConfig(), seed=seed).cost.discounted_cost
             for seed in range(30)]
    stats = summarise(costs)
    band = 2.76 * stats.std * math.sqrt(1 + 1 / stats.n)  # Student t, 29 dof, 99%
    assert abs(summary["discounted_cost"] - stats.mean) <= band, (summary["discounted_cost"], stats)
