"""A transmission at every reference change: `selftrig graph --transmit-at-reference-changes`
(trigger_controller's transmit_at_reference_changes with its reference_changes), end to end.

The case-study schedule switches the reference at 1.83 s and 8.8 s. The tau_max policy's
intervals straddle both switches; with the option on, the controller cuts the interval that
does, so the plant transmits exactly at each switch, and the bag shows it: a measurement
stamped at the switch, selftrig/tau reporting the cut interval, every stream complete.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rosutil import executable  # noqa: E402
from selftrig_ros.bag_series import read_series  # noqa: E402
from selftrig_ros.bagio import read_bag  # noqa: E402
from selftrig_ros.launcher import GRAPH_NODES, run_graph, run_overrides  # noqa: E402
from selftrig_ros.nodes.messages import NS_PER_S, stamp_ns  # noqa: E402
from selftrig_ros.nodes.trigger_controller import CASE_STUDY_CHANGES  # noqa: E402
from selftrig_ros.streams import check_streams  # noqa: E402
from selftrig_ros.topics import TAU  # noqa: E402

pytestmark = pytest.mark.graph

DOMAIN_ID = 147
DURATION = 10.0


def _run(tmp_path, name: str, **options) -> tuple[np.ndarray, np.ndarray]:
    """(transmission stamps (M,) [ns], selftrig/tau rows (D, 3): stamp [ns], tau [s], tau_max [s])."""
    bag = tmp_path / f"{name}_bag"
    overrides = run_overrides(duration=DURATION, real_time_factor=4.0, policy="tau_max", record=str(bag), **options)
    result = run_graph(domain_id=DOMAIN_ID, log_dir=tmp_path / name, timeout=180.0, overrides=overrides,
                       nodes=("recorder",) + GRAPH_NODES)
    assert result.ok, (result.problems, result.returncodes)
    check = check_streams(bag, duration=DURATION)
    assert check.complete and not check.unscheduled, check.describe()
    taus = np.array([(stamp_ns(m.message.header.stamp), m.message.vector.x, m.message.vector.y)
                     for m in read_bag(bag, topics=["/" + TAU])])
    return np.round(read_series(bag).measurement_t * NS_PER_S).astype(np.int64), taus


def test_the_plant_transmits_at_each_reference_change_only_when_asked(tmp_path):
    for name in GRAPH_NODES + ("recorder",):
        executable(name)
    changes = np.round(np.array(CASE_STUDY_CHANGES) * NS_PER_S).astype(np.int64)
    plain, _ = _run(tmp_path, "plain")
    assert not np.isin(changes, plain).any(), "the tau_max schedule already hits a switch: the test proves nothing"
    cut, taus = _run(tmp_path, "cut", transmit_at_reference_changes=True)
    assert np.isin(changes, cut).all(), (changes, cut)
    # Before the first switch nothing changes; the decision before each switch reports the cut interval.
    np.testing.assert_array_equal(cut[cut < changes[0]], plain[plain < changes[0]])
    before = taus[np.searchsorted(taus[:, 0], changes) - 1]
    np.testing.assert_array_equal(before[:, 0] + np.round(before[:, 1] * NS_PER_S).astype(np.int64), changes)
    assert (before[:, 1] < before[:, 2]).all()
