"""Case-study episode simulator: determinism, common random numbers, bounds, exact plant, losses."""

import dataclasses
import math

import numpy as np
import pytest

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.dynamics.model import control_law, error_derivative, wrap_angle
from selftrig_ros.core.estimation.particle_filter import FilterSettings
from selftrig_ros.core.policies import make_policy
from selftrig_ros.core.evaluation.simulation import CASE_STUDY_INITIAL_ERROR, EpisodeConfig, episode_streams, simulate_episode

PROBLEM = ProblemConfig()
# Fewer particles than the default keep the file fast; the loop is the same.
CONFIG = EpisodeConfig(filter=FilterSettings(n_particles=300))


def tau_max(w_hat):
    """A bound that depends on the reference, so that tau_max changes between segments."""
    return 0.25 - 0.1 * np.tanh(np.asarray(w_hat)[:, 0] - 1.0)


def policy(name, **options):
    return make_policy(name, problem=PROBLEM, tau_max=tau_max, **options)


def run(name="tau_max", seed=0, config=CONFIG, **options):
    return simulate_episode(problem=PROBLEM, policy=policy(name, **options), config=config, seed=seed)


def rk4_errors(result, x0):
    """Oracle: RK4 on the error ODE (1 ms steps), split where u or the true reference changes."""
    knots = result.reference_knots
    breaks = np.union1d(np.union1d(result.times, result.attempt_times), knots[knots <= result.times[-1]])
    x = np.asarray(x0, dtype=np.float64)
    at = {0.0: x.copy()}
    for start, end in zip(breaks[:-1], breaks[1:]):
        middle = 0.5 * (start + end)
        u = result.commands[np.searchsorted(result.attempt_times, middle, side="right") - 1]
        w = result.reference_velocities[np.searchsorted(knots, middle, side="right") - 1]
        steps = max(1, math.ceil((end - start) / 1e-3))
        h = (end - start) / steps
        for _ in range(steps):
            k1 = error_derivative(x, u, w)
            k2 = error_derivative(x + 0.5 * h * k1, u, w)
            k3 = error_derivative(x + 0.5 * h * k2, u, w)
            k4 = error_derivative(x + h * k3, u, w)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        at[end] = x.copy()
    return np.array([at[t] for t in result.times])


def test_same_seed_same_episode_and_another_seed_differs():
    first, again, other = run(seed=3), run(seed=3), run(seed=4)
    for field in dataclasses.fields(first):
        if field.name != "cost":
            np.testing.assert_array_equal(getattr(first, field.name), getattr(again, field.name), err_msg=field.name)
    assert first.cost == again.cost
    assert not np.array_equal(first.reference_velocities, other.reference_velocities)
    assert first.cost.discounted_cost != other.cost.discounted_cost


def test_common_random_numbers_across_policies():
    config = dataclasses.replace(CONFIG, initial_error=None, initial_error_box=(1.0, 1.0, 0.5))
    a = run("tau_max", seed=7, config=config)
    b = run("periodic", seed=7, config=config, period=0.1)
    assert a.attempt_times.size < b.attempt_times.size  # genuinely different decisions
    np.testing.assert_array_equal(a.reference_knots, b.reference_knots)
    np.testing.assert_array_equal(a.reference_velocities, b.reference_velocities)
    shared = a.attempt_times.size
    # The k-th transmission of every policy carries the same sensor draws.
    np.testing.assert_allclose(a.measurement_noise, b.measurement_noise[:shared], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.reference_noise, b.reference_noise[:shared], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.true_errors[0], b.true_errors[0])
    assert np.abs(a.true_errors[0]).max() > 0 and (np.abs(a.true_errors[0]) <= [1.0, 1.0, 0.5]).all()
    # And the streams really are random: another seed gives other draws.
    c = run("tau_max", seed=8, config=config)
    assert not np.allclose(c.measurement_noise[:5], a.measurement_noise[:5])
    half = np.asarray(PROBLEM.noise.nu_half_width)
    assert (np.abs(b.measurement_noise) <= half + 1e-12).all()


def test_streams_are_independent_and_named():
    streams = episode_streams((5, 2))
    draws = {name: rng.random(4) for name, rng in streams.items()}
    assert len({tuple(v) for v in draws.values()}) == len(draws)
    np.testing.assert_array_equal(episode_streams((5, 2))["sensor"].random(4), draws["sensor"])
    with pytest.raises(ConfigError, match="seed"):
        episode_streams(-1)


@pytest.mark.parametrize("name, options", [("tau_max", {}), ("periodic", {"period": 0.3}), ("event", {"event_sigma": 0.05})])
def test_every_interval_respects_tau_max(name, options):
    for seed in range(3):
        result = run(name, seed=seed, **options)
        assert np.isfinite(result.tau_maxes).all()
        assert (result.taus <= result.tau_maxes).all()
        assert (result.taus >= PROBLEM.tau_min).all()
        np.testing.assert_allclose(np.diff(result.attempt_times), result.taus[:-1], rtol=0, atol=1e-12)
        # tau_max follows the transmitted reference: longer on the slow (0.6, 0.15) segment.
        slow = (result.attempt_times > 2.5) & (result.attempt_times < 8.5)
        fast = result.attempt_times > 9.5
        assert result.tau_maxes[slow].mean() > result.tau_maxes[fast].mean()


def test_error_stays_bounded_under_the_tau_max_policy():
    for seed in range(4):
        result = run("tau_max", seed=seed)
        norms = np.linalg.norm(result.errors, axis=1)
        np.testing.assert_allclose(result.errors[0], CASE_STUDY_INITIAL_ERROR, atol=1e-12)
        assert norms.max() < 0.8, seed
        # After the transient the error sits at the noise level (nu half width 0.15 per axis).
        assert norms[result.times > 6.0].mean() < 0.25, seed


def test_plant_matches_an_rk4_oracle_and_cost_matches_an_independent_recomputation():
    result = run("tau_max", seed=1)
    oracle = rk4_errors(result, CASE_STUDY_INITIAL_ERROR)
    difference = result.errors - oracle
    difference[:, 2] = wrap_angle(difference[:, 2])
    assert np.abs(difference).max() < 1e-8
    # Errors at the transmission instants agree with the sampled trajectory where they coincide.
    on_grid = np.abs(result.attempt_times / 0.01 - np.round(result.attempt_times / 0.01)) < 1e-9
    index = np.round(result.attempt_times[on_grid] / 0.01).astype(int)
    np.testing.assert_allclose(result.true_errors[on_grid], result.errors[index], atol=1e-9)

    cost = PROBLEM.cost
    stage = oracle**2 @ np.asarray(cost.q) + result.inputs**2 @ np.asarray(cost.r)
    weighted = cost.gamma ** result.times * stage
    tracking = np.sum(np.diff(result.times) * 0.5 * (weighted[1:] + weighted[:-1]))
    sampling = cost.sampling_cost * np.sum(cost.gamma ** result.transmission_times)
    assert result.cost.tracking_cost == pytest.approx(tracking, rel=1e-7)
    assert result.cost.discounted_cost == pytest.approx(tracking + sampling, rel=1e-9)
    assert result.cost.transmissions == result.attempt_times.size


def test_held_input_is_the_control_law_on_the_estimate_and_the_measured_reference():
    result = run("periodic", seed=2, period=0.2)
    assert np.isfinite(result.estimates).all()
    # The estimate tracks the true error within a few noise widths.
    assert np.abs(result.estimates - result.true_errors).max() < 0.5
    segment = np.searchsorted(result.reference_knots, result.attempt_times, side="right") - 1
    w_hat = result.reference_velocities[segment] + result.reference_noise
    np.testing.assert_allclose(result.commands, control_law(result.estimates, w_hat, PROBLEM.gains), atol=1e-12)
    inside = (result.times >= result.attempt_times[3]) & (result.times < result.attempt_times[4])
    np.testing.assert_array_equal(result.inputs[inside], np.broadcast_to(result.commands[3], (inside.sum(), 2)))


def test_lost_transmissions_are_predicted_over_and_followed_by_tau_max():
    config = dataclasses.replace(CONFIG, drop_probability=0.3)
    lost_total = attempts = 0
    for seed in range(4):
        result = run("periodic", seed=seed, config=config, period=0.1)
        initialised = np.isfinite(result.estimates).all(axis=1)
        after_loss = result.lost & initialised
        assert after_loss.any()
        np.testing.assert_array_equal(result.taus[after_loss], result.tau_maxes[after_loss])
        assert (result.taus[~result.lost & initialised] == pytest.approx(0.1))
        np.testing.assert_array_equal(result.transmission_times, result.attempt_times[~result.lost])
        assert np.isnan(result.measurement_noise[result.lost]).all()
        assert result.cost.transmissions == (~result.lost).sum()
        # Losses across the 8.8 s switch leave the controller on the old w_hat for up to three
        # tau_max intervals (x3 grows to ~1.1 rad for seed 1); the loop recovers afterwards.
        norms = np.linalg.norm(result.errors, axis=1)
        assert norms.max() < 2.0
        assert norms[result.times > 11.0].mean() < 0.4
        lost_total += result.lost.sum()
        attempts += result.lost.size
    assert 0.22 < lost_total / attempts < 0.38


def test_first_transmission_lost_robot_waits_and_retries():
    config = dataclasses.replace(CONFIG, drop_probability=0.3)
    for seed in range(60):
        result = run("tau_max", seed=seed, config=config)
        if result.lost[0]:
            break
    else:
        pytest.fail("no seed in 0..59 lost the first transmission")
    first = int(np.argmax(~result.lost))
    assert result.taus[:first] == pytest.approx(config.initial_retry)
    assert np.isnan(result.estimates[:first]).all() and np.isnan(result.tau_maxes[:first]).all()
    assert (result.inputs[result.times < result.attempt_times[first]] == 0).all()
    assert np.isfinite(result.estimates[first:]).all()


def test_long_episode_reuses_the_last_segment():
    config = dataclasses.replace(CONFIG, horizon=20.0)
    result = run("tau_max", seed=0, config=config)
    assert result.times[-1] == pytest.approx(20.0) and result.times.size == 2001
    late = result.reference_velocities[result.reference_knots >= 8.8]
    assert np.abs(late - [2.0, 2.0]).max() <= 0.15 + 1e-12


def test_transmit_at_reference_changes_puts_a_transmission_at_each_switch():
    switches = CONFIG.schedule.starts[1:]
    plain = run("tau_max", seed=2)
    # tau_max intervals (0.15-0.35 s here) straddle both switches without the option.
    assert not any(np.isin(switches, plain.attempt_times))
    config = dataclasses.replace(CONFIG, transmit_at_reference_changes=True)
    cut = run("tau_max", seed=2, config=config)
    for switch in switches:
        first = cut.attempt_times[cut.attempt_times >= switch].min()
        assert first == switch or first == np.nextafter(switch, np.inf)
    # Exactly the two intervals that straddled a switch were shortened, each to end at it.
    shortened = cut.taus < cut.tau_maxes
    assert shortened.sum() == len(switches)
    np.testing.assert_allclose(cut.attempt_times[shortened] + cut.taus[shortened], switches, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(cut.attempt_times[cut.attempt_times < switches[0]],
                                  plain.attempt_times[plain.attempt_times < switches[0]])
    assert (cut.taus <= cut.tau_maxes).all()


@pytest.mark.parametrize("options, match", [
    ({"transmit_at_reference_changes": 1}, "transmit_at_reference_changes"),
    ({"horizon": 12.005}, "multiple of sample_period"),
    ({"drop_probability": 1.0}, "drop_probability"),
    ({"initial_error": (0, 0, 0), "initial_error_box": (1, 1, 1)}, "not both"),
    ({"initial_error": (0, 0)}, "initial_error"),
    ({"initial_error_box": (1, -1, 1)}, "initial_error_box"),
    ({"sample_period": 0.0}, "sample_period"),
])
def test_bad_episode_configs_are_rejected(options, match):
    with pytest.raises(ConfigError, match=match):
        EpisodeConfig(**options)
