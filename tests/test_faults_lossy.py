"""Fault injection: a lossy sensor link (10 %, 30 %, 50 % of the transmissions dropped).

The filter predicts through the gaps (predict-only steps), the controller answers on the
predicted estimate, and the loop must stay bounded.

Fast: the event-to-event simulator (core.evaluation.simulation: the nodes' loop without ROS, same core
objects), 20 seeded episodes per rate -> build/faults/lossy_link_fast.png.
Long (faults_long): the ROS graph itself, recorded, three runs per rate; cost and error from the
bag -> benchmarks/faults/lossy_link.png and results.json["lossy_link"].

Costs: the discounted tracking cost (x'Qx + u'Ru) is the comparable number; the realized cost
also charges S only for *received* transmissions, so it falls as losses rise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import faultutil

DROPS = (0.0, 0.1, 0.3, 0.5)
SEEDS = range(20)
#: Starts 0.5 m off; bounded = never beyond 3 m (6x the initial error) even at 50 % loss.
ERROR_BOUND_M = 3.0
DOMAIN_ID = 77
GRAPH_SEEDS = (2, 5, 8)  # plant_sim seeds (sensor noise and losses) of the graph campaign


def _episode_rows() -> list[dict]:
    from selftrig_ros.core.config import ProblemConfig
    from selftrig_ros.core.estimation.particle_filter import FilterSettings
    from selftrig_ros.core.policies import make_policy
    from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode
    from selftrig_ros.core.stability.taumax import make_tau_max

    problem = ProblemConfig()
    policy = make_policy("tau_max", problem=problem, tau_max=make_tau_max("mati", problem))
    rows = []
    for drop in DROPS:
        config = EpisodeConfig(drop_probability=drop, filter=FilterSettings(n_particles=300))
        for seed in SEEDS:
            result = simulate_episode(problem=problem, policy=policy, config=config, seed=seed)
            distance = np.hypot(result.errors[:, 0], result.errors[:, 1])
            rows.append({"drop": drop, "seed": seed, "tracking_cost": result.cost.tracking_cost,
                         "discounted_cost": result.cost.discounted_cost, "max_error_m": float(distance.max()),
                         "attempts": int(result.lost.size), "lost": int(result.lost.sum()),
                         "finite": bool(np.isfinite(result.errors).all())})
    return rows


def test_lossy_link_keeps_the_loop_bounded_in_the_event_simulator():
    rows = _episode_rows()
    faultutil.lossy_figure(faultutil.FAST_DIR / "lossy_link_fast.png", rows,
                           f"lossy link, event simulator, {len(SEEDS)} episodes per rate (fast test)")
    faultutil.write_results(faultutil.FAST_DIR, "lossy_link_fast", {"rows": rows})
    assert all(row["finite"] and math.isfinite(row["tracking_cost"]) for row in rows)
    for drop in DROPS:
        mine = [row for row in rows if row["drop"] == drop]
        attempts = sum(row["attempts"] for row in mine)
        lost = sum(row["lost"] for row in mine)
        # The link drops what it was told to (binomial, 4 standard deviations).
        assert abs(lost - drop * attempts) <= 4 * math.sqrt(attempts * drop * (1 - drop)) + 1e-9, (drop, lost, attempts)
        worst = max(row["max_error_m"] for row in mine)
        assert worst < (0.75 if drop == 0.0 else ERROR_BOUND_M), f"drop {drop}: error reached {worst:.2f} m"


@pytest.mark.faults_long
@pytest.mark.graph
def test_lossy_link_campaign_on_the_ros_graph(tmp_path):
    from rosutil import executable

    for name in ("plant_sim", "recorder"):
        executable(name)
    rows = []
    for index, (drop, seed) in enumerate((d, s) for d in DROPS for s in GRAPH_SEEDS):
        workdir = tmp_path / f"run_{index}"
        result, bag, logs = faultutil.run_recorded_graph(DOMAIN_ID, workdir, plant={"drop_probability": drop,
                                                                                    "seed": seed})
        assert result.ok, f"{result.problems}\n" + "\n".join(f"--- {n}\n{t}" for n, t in logs.items())
        rows.append({"drop": drop, "seed": seed, "wall_s": result.wall_seconds, **faultutil.bag_metrics(bag)})
    faultutil.lossy_figure(faultutil.CAMPAIGN_DIR / "lossy_link.png", rows,
                           f"lossy link, ROS graph (tau_max policy, MATI bound), {len(GRAPH_SEEDS)} x 12 s runs per rate")
    faultutil.write_results(faultutil.CAMPAIGN_DIR, "lossy_link", {"rows": rows})
    for row in rows:
        assert row["finite"], row
        assert row["max_error_m"] < (0.75 if row["drop"] == 0.0 else ERROR_BOUND_M), row
    assert all((row["lost"] > 0) == (row["drop"] > 0) for row in rows), [(r["drop"], r["lost"]) for r in rows]
