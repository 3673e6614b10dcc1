"""Triggering policies: bounds, the ADP minimum, event rule behaviour, factory errors."""

import numpy as np
import pytest

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError, InvalidInputError
from selftrig_ros.core.policies import POLICY_NAMES, AdpPolicy, EventPolicy, make_policy, until_reference_change

PROBLEM = ProblemConfig()


def tau_max(w_hat):
    return np.full(np.asarray(w_hat).shape[0], 0.8)


def bowl(features):
    x = features[:, :3]
    return 60.0 + 2.0 * (x[:, 0] ** 2 + x[:, 1] ** 2) + 10.0 * x[:, 2] ** 2 + 15.0 / (1 - 0.96**0.4)


@pytest.mark.parametrize("name", POLICY_NAMES)
def test_every_policy_respects_the_stabilising_bound(name):
    rng = np.random.default_rng(0)
    policy = make_policy(name, problem=PROBLEM, tau_max=tau_max, value_fn=bowl, rng=np.random.default_rng(1))
    for _ in range(5 if name == "rollout" else 40):
        x = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)])
        decision = policy.decide(x, np.array([1.0, 1.0]))
        assert PROBLEM.tau_min <= decision.tau <= decision.tau_max == 0.8
        assert decision.u.shape == (2,) and np.isfinite(decision.u).all()


def test_adp_decision_is_the_minimum_of_a_dense_q_curve():
    policy = AdpPolicy(problem=PROBLEM, tau_max=tau_max, value_fn=bowl)
    rng = np.random.default_rng(2)
    for _ in range(10):
        x = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1)])
        decision = policy.decide(x, np.array([1.0, 1.0]))
        dense = np.linspace(PROBLEM.tau_min, 0.8, 400)
        q = policy.q_curve(x[None, :], np.array([[1.0, 1.0]]), dense)
        assert decision.expected_cost <= q.min() + 1e-3 * abs(q.min())
        assert decision.expected_cost == pytest.approx(policy.q_curve(x[None, :], np.array([[1.0, 1.0]]), np.array([decision.tau]))[0])


def test_event_rule_samples_sooner_with_a_tighter_threshold():
    x = np.array([2.0, -1.0, 0.4])
    loose = EventPolicy(problem=PROBLEM, tau_max=tau_max, sigma=0.8).decide(x, np.array([1.0, 1.0]))
    tight = EventPolicy(problem=PROBLEM, tau_max=tau_max, sigma=0.1).decide(x, np.array([1.0, 1.0]))
    assert tight.tau < loose.tau


def test_periodic_policy_is_clipped_to_tau_max():
    decision = make_policy("periodic", problem=PROBLEM, tau_max=tau_max, period=2.0).decide(np.zeros(3), np.ones(2))
    assert decision.tau == 0.8 and decision.info["clipped"]


def test_factory_errors_name_the_problem():
    with pytest.raises(ConfigError, match="bogus"):
        make_policy("bogus", problem=PROBLEM, tau_max=tau_max)
    with pytest.raises(ConfigError, match="value function"):
        make_policy("adp", problem=PROBLEM, tau_max=tau_max)
    with pytest.raises(ConfigError, match="period"):
        make_policy("periodic", problem=PROBLEM, tau_max=tau_max, period=0.0)


def test_non_finite_estimates_are_rejected():
    policy = make_policy("tau_max", problem=PROBLEM, tau_max=tau_max)
    with pytest.raises(InvalidInputError, match="nan"):
        policy.decide(np.array([np.nan, 0.0, 0.0]), np.ones(2))


@pytest.mark.parametrize("t, tau, expected", [
    (0.0, 0.5, 0.5),  # no change within the interval
    (1.5, 0.33, 1.83 - 1.5),  # cut at the change
    (1.5, 0.33 + 1e-12, 1.83 - 1.5),
    (1.825, 0.3, 0.01),  # closer than tau_min: the earliest transmission after it
    (1.83, 0.5, 0.5),  # at the change itself: the next one is 8.8 s
    (8.5, 0.3, 0.3),  # ends exactly at it: nothing to cut
    (9.0, 0.4, 0.4),  # after the last change
])
def test_until_reference_change(t, tau, expected):
    interval = until_reference_change(t, tau, (1.83, 8.8), 0.01)
    assert interval == pytest.approx(expected, abs=1e-15)
    for change in (1.83, 8.8):
        if t < change < t + tau:
            assert t + interval >= change  # the next transmission sees the new reference


def test_until_reference_change_rounds_up_onto_the_change():
    # For 18 of these t, t + (0.3 - t) rounds to just below 0.3: the old reference would be measured.
    for t in np.linspace(0.0, 0.29, 2901):
        interval = until_reference_change(float(t), 1.0, (0.3,), 1e-4)
        assert float(t) + interval >= 0.3 and interval - (0.3 - float(t)) <= 1e-15
