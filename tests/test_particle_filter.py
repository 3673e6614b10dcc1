"""Particle filter under intermittent feedback (paper III-E): accuracy, lost transmissions,
re-initialisation, determinism, resampling against filterpy, validation."""

from dataclasses import dataclass, field

import filterpy.monte_carlo as fp_mc
import filterpy.monte_carlo.resampling as fp_resampling
import numpy as np
import pytest

from selftrig_ros.core.config import ProblemConfig, from_mapping
from selftrig_ros.core.errors import ConfigError, InvalidInputError, NotInitialisedError, ShapeError
from selftrig_ros.core.dynamics.model import control_law, flow, wrap_angle
from selftrig_ros.core.estimation.particle_filter import (
    FilterSettings,
    ParticleFilter,
    stratified_indices,
    stratified_resample,
    systematic_indices,
    systematic_resample,
)
from selftrig_ros.core.dynamics.reference import ReferenceSchedule

PROBLEM = ProblemConfig()
E_W = np.asarray(PROBLEM.noise.e_w_half_width)
NU = np.asarray(PROBLEM.noise.nu_half_width)


def make_filter(seed, **settings):
    return ParticleFilter(problem=PROBLEM, settings=FilterSettings(**settings), rng=np.random.default_rng(seed))


def angle_aware_error(a, b):
    d = np.asarray(a, dtype=np.float64) - b
    d[..., 2] = wrap_angle(d[..., 2])
    return d


# ------------------------------------------------------------------------------------------
# Closed loop of the case study (kept here: the evaluation simulator belongs to core.evaluation.simulation)
# ------------------------------------------------------------------------------------------


@dataclass
class LoopRecord:
    filter_errors: list = field(default_factory=list)      # at every transmission instant
    measurement_errors: list = field(default_factory=list)  # at received transmissions only
    estimates: list = field(default_factory=list)

    def rmse(self, errors):
        return float(np.sqrt(np.mean(np.square(errors))))


def run_case_study(*, seed, interval, drop_probability=0.0, horizon=12.0, x0=(0.6, -0.4, 0.5), **settings):
    """Closed loop of Sec. IV with a fixed transmission interval.

    Truth: x evolves by core.dynamics.model.flow under the paper's reference schedule, split at the
    schedule switches inside an interval; over each interval the true w_p is the nominal
    schedule minus one e_w ~ U(e_w box) (w_hat = nominal at the transmission instant).
    Controller: u = control_law(filter mean, w_hat), held. Sensor: y_hat = x + nu, nu uniform.
    """
    world = np.random.default_rng([seed, 0])
    pf = make_filter([seed, 1], **settings)
    schedule = ReferenceSchedule.case_study()
    record = LoopRecord()

    def measure(x):
        y_hat = x + world.uniform(-NU, NU)
        y_hat[2] = wrap_angle(y_hat[2])
        return y_hat

    x = np.asarray(x0, dtype=np.float64)
    estimate = pf.initialise(measure(x))
    t = 0.0
    for _ in range(int(round(horizon / interval))):
        w_hat = schedule.nominal(t)[0]
        u = control_law(estimate.mean[None], w_hat[None], PROBLEM.gains)[0]
        e_w = world.uniform(-E_W, E_W)
        knots = [t, *(s for s in schedule.starts if t < s < t + interval), t + interval]
        for start, end in zip(knots[:-1], knots[1:]):
            w_true = schedule.nominal(start)[0] - e_w
            x = flow(x[None], u[None], w_true[None], np.array([end - start]))[0]
        t += interval
        y_hat = measure(x)
        lost = world.random() < drop_probability
        estimate = pf.step(u, w_hat, interval, None if lost else y_hat)
        record.estimates.append(estimate)
        record.filter_errors.append(angle_aware_error(estimate.mean, x))
        if not lost:
            record.measurement_errors.append(angle_aware_error(y_hat, x))
    return record


@pytest.mark.parametrize(("interval", "max_mean_ratio"), [(0.3, 0.85), (0.1, 0.5)])
def test_case_study_filter_rmse_is_below_raw_measurement_rmse(interval, max_mean_ratio):
    ratios = []
    for seed in range(10):
        record = run_case_study(seed=seed, interval=interval)
        filter_rmse = record.rmse(record.filter_errors)
        measurement_rmse = record.rmse(record.measurement_errors)
        assert filter_rmse < measurement_rmse, (seed, filter_rmse, measurement_rmse)
        ratios.append(filter_rmse / measurement_rmse)
    # Margin over 10 seeds (measured: mean ratio 0.66, max 0.79 at 0.3 s; mean 0.39, max 0.45 at 0.1 s).
    assert np.mean(ratios) < max_mean_ratio, ratios


def test_case_study_with_lost_transmissions_stays_below_raw_measurement_rmse():
    ratios = []
    for seed in range(10):
        record = run_case_study(seed=seed, interval=0.1, drop_probability=0.3)
        assert len(record.measurement_errors) < len(record.filter_errors)
        ratios.append(record.rmse(record.filter_errors) / record.rmse(record.measurement_errors))
    assert max(ratios) < 1.0, ratios  # measured: mean 0.45, max 0.51


# ------------------------------------------------------------------------------------------
# Lost transmissions and re-initialisation
# ------------------------------------------------------------------------------------------


def test_predict_only_grows_covariance_and_tracks_the_state():
    rng = np.random.default_rng(7)
    pf = make_filter(3)
    x = np.array([0.4, -0.3, 0.2])
    pf.initialise(x + rng.uniform(-NU, NU))
    w_hat = np.array([1.0, 1.0])
    u = control_law(pf.estimate().mean[None], w_hat[None], PROBLEM.gains)[0]
    traces = [np.trace(pf.estimate().covariance)]
    for _ in range(6):
        estimate = pf.step(u, w_hat, 0.3, None)
        x = flow(x[None], u[None], (w_hat - rng.uniform(-E_W, E_W))[None], np.array([0.3]))[0]
        traces.append(np.trace(estimate.covariance))
        residual = angle_aware_error(x, estimate.mean)
        mahalanobis = float(np.sqrt(residual @ np.linalg.solve(estimate.covariance, residual)))
        assert mahalanobis < 4.0, mahalanobis  # chi-square(3) 99.9 % quantile is 4.03^2
        assert not estimate.reinitialised
        np.testing.assert_allclose(pf.weights, 1.0 / 1000)  # predict-only leaves the weights
    assert all(later > earlier for earlier, later in zip(traces, traces[1:])), traces
    # x3(tau) = x3 + (w_hat_r - e_w_r - w) tau with independent e_w_r: each interval adds exactly
    # var(e_w_r) tau^2 = (0.3^2 / 3) 0.3^2 to the heading variance.
    heading_variance_growth = estimate.covariance[2, 2] - NU[2] ** 2 / 3
    assert heading_variance_growth == pytest.approx(6 * E_W[1] ** 2 / 3 * 0.3**2, rel=0.15)

    consistent = x + rng.uniform(-NU, NU)
    updated = pf.update(consistent)
    assert not updated.reinitialised
    assert np.trace(updated.covariance) < traces[-1]


def test_measurement_far_from_the_cloud_reinitialises_around_it():
    pf = make_filter(5)
    pf.initialise([0.0, 0.0, 0.0])
    pf.predict([1.0, 1.0], [1.0, 1.0], 0.1)
    far = np.array([2.0, -1.0, 2.5])
    estimate = pf.update(far)
    assert estimate.reinitialised
    assert np.all(np.abs(angle_aware_error(pf.particles, far)) <= NU)
    np.testing.assert_allclose(estimate.mean, far, atol=0.02)
    np.testing.assert_allclose(np.diag(estimate.covariance), NU**2 / 3, rtol=0.15)
    assert estimate.ess == pytest.approx(1000)
    assert not pf.estimate().reinitialised


def test_resize_keeps_the_distribution_with_equal_weights_and_validates_the_count():
    pf = make_filter(11)
    pf.initialise([0.2, -0.1, 0.3])
    pf.predict([1.0, 1.0], [1.0, 1.0], 0.4)
    pf.update([0.3, -0.05, 0.35])
    before = pf.estimate()
    pf.resize(4000)
    assert pf.particles.shape == (4000, 3) and pf.settings.n_particles == 4000
    np.testing.assert_allclose(pf.weights, 1 / 4000)
    after = pf.estimate()
    np.testing.assert_allclose(after.mean, before.mean, atol=0.01)
    np.testing.assert_allclose(np.diag(after.covariance), np.diag(before.covariance), rtol=0.15)
    pf.resize(50)
    assert pf.particles.shape == (50, 3)
    pf.predict([1.0, 1.0], [1.0, 1.0], 0.1)  # the filter runs on at the new size
    assert pf.particles.shape == (50, 3)
    with pytest.raises(ConfigError, match="n_particles"):
        pf.resize(1)
    assert pf.particles.shape == (50, 3), "a refused resize changes nothing"
    fresh = make_filter(12)
    fresh.resize(10)
    fresh.initialise([0.0, 0.0, 0.0])
    assert fresh.particles.shape == (10, 3)


def test_soft_edge_keeps_weights_when_the_measurement_is_just_outside_the_cloud():
    pf = make_filter(6)
    pf.initialise([0.0, 0.0, 0.0])
    # Cloud spans [-0.15, 0.15]; this measurement's box starts 0.1 beyond the cloud along x1,
    # so a hard box likelihood would zero every weight. Soft: log-likelihood >= -12.5 > -18.
    estimate = pf.update([0.4, 0.0, 0.0])
    weights = pf.weights
    assert not estimate.reinitialised
    assert np.all(np.isfinite(weights)) and weights.sum() == pytest.approx(1.0)
    assert 1.0 <= estimate.ess < 100
    assert estimate.mean[0] > 0.12  # pulled to the particles nearest the measurement


def test_low_ess_triggers_resampling_on_the_next_predict():
    pf = make_filter(8, roughening=0.0)
    pf.initialise([0.0, 0.0, 0.0])
    estimate = pf.update([0.25, 0.0, 0.0])  # only particles with x1 > 0.1 stay in the box
    assert estimate.ess < 0.5 * 1000
    before = pf.particles.copy()
    pf.predict([1.0, 0.0], [0.0, 0.0], 0.0)  # tau = 0: only the resampling changes the cloud
    np.testing.assert_allclose(pf.weights, 1.0 / 1000)
    after = pf.particles
    originals = {row.tobytes() for row in before}
    assert all(row.tobytes() in originals for row in after)  # copies, no roughening
    assert len({row.tobytes() for row in after}) < 0.6 * 1000  # low-weight particles dropped
    np.testing.assert_allclose(after.mean(axis=0), estimate.mean, atol=0.01)


def test_circular_mean_and_wrapped_covariance_across_pi():
    pf = make_filter(9)
    estimate = pf.initialise([0.0, 0.0, np.pi - 0.05])
    assert abs(wrap_angle(estimate.mean[2] - (np.pi - 0.05))) < 0.02
    assert -np.pi < estimate.mean[2] <= np.pi
    assert estimate.covariance[2, 2] == pytest.approx(NU[2] ** 2 / 3, rel=0.15)
    np.testing.assert_array_equal(estimate.covariance, estimate.covariance.T)
    assert np.all(pf.particles[:, 2] > -np.pi) and np.all(pf.particles[:, 2] <= np.pi)


def test_outputs_are_read_only():
    pf = make_filter(10)
    estimate = pf.initialise([0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        pf.particles[0, 0] = 1.0
    with pytest.raises(ValueError):
        estimate.mean[0] = 1.0


# ------------------------------------------------------------------------------------------
# Determinism
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("resampler", ["systematic", "stratified"])
def test_seeded_runs_are_bit_identical(resampler):
    first = run_case_study(seed=4, interval=0.3, drop_probability=0.3, resampler=resampler)
    second = run_case_study(seed=4, interval=0.3, drop_probability=0.3, resampler=resampler)
    assert len(first.estimates) == len(second.estimates)
    for a, b in zip(first.estimates, second.estimates):
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.covariance, b.covariance)
        assert a.ess == b.ess and a.reinitialised == b.reinitialised
    other = run_case_study(seed=5, interval=0.3, drop_probability=0.3, resampler=resampler)
    assert not np.array_equal(first.estimates[-1].mean, other.estimates[-1].mean)


def _filters_in_lockstep(seed=9, n=300):
    settings = FilterSettings(n_particles=n, resample_threshold=0.9)  # resamples often: exercises the rng
    return [ParticleFilter(problem=PROBLEM, settings=settings, rng=np.random.default_rng(seed)) for _ in range(2)]


def _assert_same_filter(a, b):
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert a._rng.bit_generator.state == b._rng.bit_generator.state


def test_prepared_prediction_gives_bit_identical_steps():
    plain, prepared = _filters_in_lockstep()
    rng = np.random.default_rng(2)
    for f in (plain, prepared):
        f.initialise([1.0, -1.0, 0.3])
    for _ in range(30):
        u, w_hat, tau = rng.uniform(0.5, 1.5, 2), rng.uniform(0.5, 1.5, 2), float(rng.uniform(0.05, 0.8))
        y = rng.uniform(-0.2, 0.2, 3) + plain.estimate().mean
        prepared.prepare_predict(u, w_hat, tau)
        np.testing.assert_array_equal(plain.step(u, w_hat, tau, y).mean, prepared.step(u, w_hat, tau, y).mean)
    _assert_same_filter(plain, prepared)
    assert prepared.prepared_used == 30 and prepared.prepared_discarded == 0


def test_prepared_prediction_for_another_interval_is_discarded_without_a_trace():
    plain, prepared = _filters_in_lockstep()
    for f in (plain, prepared):
        f.initialise([0.5, 0.5, -0.2])
    u, w_hat = np.array([1.0, 0.8]), np.array([1.0, 1.0])
    prepared.prepare_predict(u, w_hat, 0.4)
    plain.step(u, w_hat, 0.35, [0.4, 0.5, -0.1])
    prepared.step(u, w_hat, 0.35, [0.4, 0.5, -0.1])  # the fallback came earlier than scheduled
    _assert_same_filter(plain, prepared)
    prepared.prepare_predict(u, w_hat, 0.4)
    prepared.update([0.4, 0.5, -0.1])  # the cloud changed: the preparation is stale
    plain.update([0.4, 0.5, -0.1])
    for f in (plain, prepared):
        f.predict(u, w_hat, 0.4)
    _assert_same_filter(plain, prepared)
    assert prepared.prepared_used == 0 and prepared.prepared_discarded == 2


def test_filter_does_not_touch_the_global_numpy_rng():
    np.random.seed(123)
    expected = np.random.random()
    np.random.seed(123)
    run_case_study(seed=0, interval=0.3)
    assert np.random.random() == expected


# ------------------------------------------------------------------------------------------
# Resampling: same indices as filterpy, guarded against weights that do not sum to 1
# ------------------------------------------------------------------------------------------


def random_weights(seed, n=257):
    rng = np.random.default_rng(seed)
    weights = rng.exponential(size=n) ** 3
    weights[rng.random(n) < 0.3] = 0.0  # zero weights must be skipped exactly as filterpy does
    return weights / weights.sum()


@pytest.mark.parametrize("seed", range(5))
def test_systematic_indices_equal_filterpy_on_the_same_draw(seed):
    weights = random_weights(seed)
    np.random.seed(seed)
    expected = fp_mc.systematic_resample(weights)
    np.random.seed(seed)
    np.testing.assert_array_equal(systematic_indices(weights, np.random.random()), expected)


@pytest.mark.parametrize("seed", range(5))
def test_stratified_indices_equal_filterpy_on_the_same_draws(seed):
    weights = random_weights(seed)
    np.random.seed(seed)
    expected = fp_mc.stratified_resample(weights)
    np.random.seed(seed)
    np.testing.assert_array_equal(stratified_indices(weights, np.random.random(weights.size)), expected)


@pytest.mark.parametrize("weights", [[0.25, 0.25, 0.25, 0.25], [0.5, 0.0, 0.25, 0.25], [0.0, 0.75, 0.0, 0.25]])
def test_positions_on_a_cumulative_boundary_select_like_filterpy(monkeypatch, weights):
    # Offset 0 puts positions exactly on cumulative sums: filterpy takes the next particle.
    weights = np.asarray(weights)
    monkeypatch.setattr(fp_resampling, "random", lambda *size: np.zeros(size) if size else 0.0)
    np.testing.assert_array_equal(systematic_indices(weights, 0.0), fp_resampling.systematic_resample(weights))
    np.testing.assert_array_equal(
        stratified_indices(weights, np.zeros(weights.size)), fp_resampling.stratified_resample(weights)
    )


def test_weights_summing_below_one_never_index_out_of_range(monkeypatch):
    weights = np.full(1000, (1.0 - 1e-9) / 1000)
    largest_draw = np.nextafter(1.0, 0.0)
    # filterpy walks past the end on this input (docs/design.md 4) ...
    monkeypatch.setattr(fp_resampling, "random", lambda *size: np.full(size, largest_draw) if size else largest_draw)
    with pytest.raises(IndexError):
        fp_resampling.systematic_resample(weights)
    # ... the guarded versions do not.
    assert systematic_indices(weights, largest_draw).max() == 999
    assert stratified_indices(weights, np.full(1000, largest_draw)).max() == 999
    for resample in (systematic_resample, stratified_resample):
        indexes = resample(weights, np.random.default_rng(0))
        assert indexes.min() >= 0 and indexes.max() <= 999


def test_unnormalised_weights_resample_like_normalised_ones():
    weights = random_weights(11)
    np.testing.assert_array_equal(systematic_indices(3.0 * weights, 0.37), systematic_indices(weights, 0.37))


def test_systematic_resampling_keeps_floor_or_ceil_copies():
    weights = random_weights(12)
    counts = np.bincount(systematic_resample(weights, np.random.default_rng(1)), minlength=weights.size)
    expected = weights * weights.size
    assert np.all(counts >= np.floor(expected) - 1e-9) and np.all(counts <= np.ceil(expected) + 1e-9)
    assert counts.sum() == weights.size


@pytest.mark.parametrize("weights", [[], [0.5, np.nan], [0.5, -0.1], [0.0, 0.0]])
def test_resampling_rejects_invalid_weights(weights):
    with pytest.raises((InvalidInputError, ShapeError)):
        systematic_indices(weights, 0.5)


# ------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"n_particles": 1}, "n_particles"),
        ({"n_particles": 10.5}, "10.5"),
        ({"n_particles": True}, "True"),
        ({"resample_threshold": 0.0}, "resample_threshold"),
        ({"resample_threshold": 1.5}, "1.5"),
        ({"resampler": "multinomial"}, "multinomial"),
        ({"soft_edge": 0.0}, "soft_edge"),
        ({"soft_edge": float("nan")}, "nan"),
        ({"roughening": -0.1}, "-0.1"),
        ({"reinit_log_likelihood": 0.0}, "reinit_log_likelihood"),
    ],
)
def test_settings_reject_invalid_values_by_name(kwargs, named):
    with pytest.raises(ConfigError, match=named):
        FilterSettings(**kwargs)


def test_settings_from_mapping_gives_an_integer_particle_count():
    settings = from_mapping(FilterSettings, {"n_particles": 500, "resampler": "stratified"})
    assert settings.n_particles == 500 and isinstance(settings.n_particles, int)


def test_use_before_initialise_is_an_error():
    pf = make_filter(0)
    with pytest.raises(NotInitialisedError):
        pf.predict([1.0, 1.0], [1.0, 1.0], 0.1)
    with pytest.raises(NotInitialisedError):
        pf.update([0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("call", "error", "named"),
    [
        (lambda pf: pf.update([0.0, np.nan, 0.0]), InvalidInputError, "nan"),
        (lambda pf: pf.update([0.0, 0.0]), ShapeError, "measurement"),
        (lambda pf: pf.update(np.zeros((2, 3))), ShapeError, "measurement"),
        (lambda pf: pf.predict([1.0, 1.0], [1.0, 1.0], -0.1), InvalidInputError, "-0.1"),
        (lambda pf: pf.predict([1.0, 1.0], [1.0, 1.0], np.inf), InvalidInputError, "inf"),
        (lambda pf: pf.predict([1.0, 1.0, 0.0], [1.0, 1.0], 0.1), ShapeError, "u"),
        (lambda pf: pf.predict([1.0, 1.0], [np.inf, 1.0], 0.1), InvalidInputError, "w_hat"),
        (lambda pf: pf.step([1.0, 1.0], [1.0, 1.0], 0.1, [0.0, 0.0, np.inf]), InvalidInputError, "measurement"),
        (lambda pf: pf.initialise("abc"), InvalidInputError, "measurement"),
    ],
)
def test_invalid_inputs_are_rejected_by_name(call, error, named):
    pf = make_filter(1)
    pf.initialise([0.0, 0.0, 0.0])
    before = pf.particles.copy(), pf.weights
    with pytest.raises(error, match=named):
        call(pf)
    # A rejected input leaves the filter as it was (the ROS node counts it and carries on).
    np.testing.assert_array_equal(pf.particles, before[0])
    np.testing.assert_array_equal(pf.weights, before[1])
