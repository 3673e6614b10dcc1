"""Approximation architectures: fitting, determinism, state round trips, Desired Properties."""

import numpy as np
import pytest
import torch

from selftrig_ros.core.dp.approximators import (
    FEATURES,
    ValueApproximator,
    clip_features,
    desired_properties,
    make_approximator,
)
from selftrig_ros.core.config import Domain
from selftrig_ros.core.errors import ConfigError, ConfigTypeError, InvalidInputError, ModelFileError, ShapeError

torch.set_num_threads(1)  # the MLP batches are tiny; threads only add contention here
DOMAIN = Domain()
LOW = np.array([-100.0, -100.0, -np.pi, 0.2, -0.2])
HIGH = np.array([100.0, 100.0, np.pi, 2.4, 2.4])

# Small grids on the axes the test function does not depend on keep the files fast.
CONFIGS = {
    "mlp": {"kind": "mlp", "lr": 1e-2, "output_offset": 500.0, "output_scale": 500.0},
    "rbf": {"kind": "rbf", "centres_per_axis": [11, 11, 3, 3, 3], "lr": 0.5},
    "grid": {"kind": "grid", "points_per_axis": [11, 11, 3, 2, 2], "update": "nlms", "lr": 0.5},
    "quadratic_residual": {"kind": "quadratic_residual", "hidden": 16, "window_radius": 30.0, "lr": 0.05,
                           "steps_per_fit": 5, "initial_value": 500.0},
    "polynomial": {"kind": "polynomial", "degree": 2, "window_radius": 0.0, "initial_value": 500.0},
}


def bowl(features):
    """A smooth value-like function: 200 at the origin, 1800 at the corners of C_x."""
    return 200.0 + 0.08 * (features[:, 0] ** 2 + features[:, 1] ** 2)


def uniform_features(rng, n):
    return rng.uniform(LOW, HIGH, (n, 5))


def make(kind, seed=1, **overrides):
    return make_approximator({**CONFIGS[kind], **overrides}, domain=DOMAIN, rng=np.random.default_rng(seed))


def train(approximator, rng, batches, size=256):
    for _ in range(batches):
        features = uniform_features(rng, size)
        approximator.fit_step(features, bowl(features))


@pytest.mark.parametrize("kind, batches, rms_limit", [("mlp", 150, 25.0), ("rbf", 150, 25.0), ("grid", 150, 25.0)])
def test_fits_smooth_bowl(kind, batches, rms_limit):
    rng = np.random.default_rng(7)
    approximator = make(kind)
    assert isinstance(approximator, ValueApproximator) and approximator.kind == kind
    test = uniform_features(rng, 4000)
    initial_rms = np.sqrt(np.mean((approximator.predict(test) - bowl(test)) ** 2))
    train(approximator, rng, batches)
    rms = np.sqrt(np.mean((approximator.predict(test) - bowl(test)) ** 2))
    # The bowl spans 1600 cost units: 25 is 1.6 % of the range, against ~500+ before training.
    assert rms < rms_limit < initial_rms


def test_grid_average_rule_fits_node_targets_exactly():
    approximator = make_approximator({"kind": "grid", "points_per_axis": [5, 5, 3, 2, 2]},
                                     domain=DOMAIN, rng=np.random.default_rng(0))
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(LOW, HIGH, (5, 5, 3, 2, 2))]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 5)
    approximator.fit_step(nodes, bowl(nodes))
    np.testing.assert_allclose(approximator.predict(nodes), bowl(nodes), rtol=0, atol=1e-9)
    # Between nodes multilinear interpolation of the quadratic errs by at most h^2/8 * f'' = 200.
    between = uniform_features(np.random.default_rng(1), 2000)
    assert np.abs(approximator.predict(between) - bowl(between)).max() <= 200.0 + 1e-9


def test_grid_average_rule_is_max_norm_nonexpansive():
    """Two value functions fitted to targets that differ by at most delta differ by at most delta."""
    rng = np.random.default_rng(3)
    first, second = make("grid", update="average", lr=1.0), make("grid", update="average", lr=1.0)
    features = uniform_features(rng, 500)
    targets = bowl(features)
    first.fit_step(features, targets)
    second.fit_step(features, targets + rng.uniform(-5.0, 5.0, targets.shape))
    probe = uniform_features(rng, 5000)
    assert np.abs(first.predict(probe) - second.predict(probe)).max() <= 5.0


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_same_rng_same_model_and_state_round_trip_is_bit_exact(kind):
    rng = np.random.default_rng(11)
    first, second = make(kind, seed=5), make(kind, seed=5)
    train(first, np.random.default_rng(2), 5)
    train(second, np.random.default_rng(2), 5)
    probe = uniform_features(rng, 3000)
    np.testing.assert_array_equal(first.predict(probe), second.predict(probe))

    fresh = make(kind, seed=99)
    fresh.load_state_dict(first.state_dict())
    np.testing.assert_array_equal(fresh.predict(probe), first.predict(probe))
    rebuilt = make_approximator(first.config(), domain=DOMAIN, rng=np.random.default_rng(0))
    rebuilt.load_state_dict(first.state_dict())
    np.testing.assert_array_equal(rebuilt.predict(probe), first.predict(probe))


def test_mlp_seed_changes_initialisation():
    probe = uniform_features(np.random.default_rng(0), 100)
    assert not np.array_equal(make("mlp", seed=1).predict(probe), make("mlp", seed=2).predict(probe))


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_clone_is_independent(kind):
    rng = np.random.default_rng(4)
    original = make(kind)
    train(original, rng, 3)
    probe = uniform_features(rng, 500)
    reference = original.predict(probe)
    copy = original.clone()
    np.testing.assert_array_equal(copy.predict(probe), reference)
    features = uniform_features(rng, 64)
    copy.fit_step(features, bowl(features) + 300.0)
    np.testing.assert_array_equal(original.predict(probe), reference)
    assert not np.array_equal(copy.predict(probe), reference)
    # And the other way round: training the original leaves the copy alone.
    copied = copy.predict(probe)
    original.fit_step(features, bowl(features) - 300.0)
    np.testing.assert_array_equal(copy.predict(probe), copied)


def test_mlp_clone_continues_training_identically():
    """clone() copies the Adam moments too, so clone and original evolve in lockstep."""
    rng = np.random.default_rng(5)
    original = make("mlp")
    train(original, rng, 3)
    copy = original.clone()
    features = uniform_features(rng, 64)
    assert original.fit_step(features, bowl(features)) == copy.fit_step(features, bowl(features))
    probe = uniform_features(rng, 200)
    np.testing.assert_array_equal(original.predict(probe), copy.predict(probe))


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_fit_step_returns_loss_before_the_step(kind):
    rng = np.random.default_rng(6)
    approximator = make(kind)
    features = uniform_features(rng, 128)
    targets = bowl(features)
    expected = np.mean((approximator.predict(features) - targets) ** 2)
    loss = approximator.fit_step(features, targets)
    assert loss == pytest.approx(expected, rel=1e-9)
    assert np.mean((approximator.predict(features) - targets) ** 2) < loss


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_predict_shapes_clipping_and_validation(kind):
    approximator = make(kind)
    row = np.array([10.0, -5.0, 0.3, 1.0, 1.0])
    single = approximator.predict(row)
    assert single.shape == (1,) and single.dtype == np.float64
    outside = np.array([[500.0, -5.0, 0.3, 1.0, 1.0], [10.0, -5.0, 0.3, 9.0, -4.0]])
    clipped, count = clip_features(outside, DOMAIN)
    assert count == 2
    np.testing.assert_array_equal(approximator.predict(outside), approximator.predict(clipped))
    with pytest.raises(ShapeError):
        approximator.predict(np.zeros((3, 4)))
    with pytest.raises(InvalidInputError, match="row 1"):
        approximator.predict(np.array([row, [np.nan, 0, 0, 1, 1]]))
    with pytest.raises(ShapeError):
        approximator.fit_step(np.tile(row, (3, 1)), np.zeros(2))
    with pytest.raises(InvalidInputError, match="index 0"):
        approximator.fit_step(row, np.array([np.inf]))


def test_clip_features_counts_rows_not_entries():
    features = np.array([[0.0, 0.0, 0.0, 1.0, 1.0], [200.0, -200.0, 4.0, 1.0, 1.0]])
    clipped, count = clip_features(features, DOMAIN)
    assert count == 1
    np.testing.assert_array_equal(clipped[1], [100.0, -100.0, np.pi, 1.0, 1.0])
    np.testing.assert_array_equal(clipped[0], features[0])
    assert FEATURES == ("x1", "x2", "x3", "v_r", "w_r")


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_load_state_dict_rejects_wrong_keys_and_shapes(kind):
    approximator = make(kind)
    state = approximator.state_dict()
    key = sorted(state)[0]
    bad = dict(state)
    bad[key] = torch.zeros(tuple(s + 1 for s in state[key].shape), dtype=torch.float64)
    with pytest.raises(ModelFileError, match=rf"{key}.*shape"):
        approximator.load_state_dict(bad)
    with pytest.raises(ModelFileError, match="missing"):
        approximator.load_state_dict({k: v for k, v in state.items() if k != key})
    with pytest.raises(ModelFileError, match="finite"):
        approximator.load_state_dict({**state, key: torch.full_like(state[key], float("nan"))})


def test_config_errors_name_the_offender():
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="'svm'"):
        make_approximator({"kind": "svm"}, domain=DOMAIN, rng=rng)
    with pytest.raises(ConfigError, match="hiden"):
        make_approximator({"kind": "mlp", "hiden": 10}, domain=DOMAIN, rng=rng)
    with pytest.raises(ConfigError, match="centres_per_axis"):
        make_approximator({"kind": "rbf", "centres_per_axis": [2, 11, 11, 5, 5]}, domain=DOMAIN, rng=rng)
    with pytest.raises(ConfigTypeError, match="points_per_axis"):
        make_approximator({"kind": "grid", "points_per_axis": [5, 5]}, domain=DOMAIN, rng=rng)
    with pytest.raises(ConfigTypeError, match="hidden"):
        make_approximator({"kind": "mlp", "hidden": 10.5}, domain=DOMAIN, rng=rng)
    with pytest.raises(ConfigError, match="update"):
        make_approximator({"kind": "grid", "update": "mean"}, domain=DOMAIN, rng=rng)
    with pytest.raises(ConfigError, match="lr"):
        make_approximator({"kind": "grid", "lr": 1.5}, domain=DOMAIN, rng=rng)
    config = make("grid").config()
    with pytest.raises(ConfigError, match="domain"):
        make_approximator(config, domain=Domain(x_half_width=50.0), rng=rng)


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_config_is_json_and_complete(kind):
    import json

    config = make(kind).config()
    assert json.loads(json.dumps(config)) == config
    assert config["kind"] == kind and config["domain"]["x_half_width"] == 100.0
    assert make_approximator(config, domain=DOMAIN, rng=np.random.default_rng(0)).config() == config


def _single_update(kind, seed=8, **overrides):
    rng = np.random.default_rng(seed)
    before = make(kind, **overrides)
    train(before, rng, 20)
    after = before.clone()
    point = np.array([20.0, -30.0, 0.5, 1.2, 0.9])
    target = float(bowl(point[None])[0]) + 80.0
    after.fit_step(point, np.array([target]))
    return before, after, point, target


# Largest changed share of the volume for one update, from the geometry (x1, x2 spacing
# h = 0.2 normalised; the coarse axes change entirely). Grid: the nodes of x''s cell change,
# which moves that cell and its two neighbours, 3h / 2 of each axis: 0.09. RBF: centres within
# R = 1.5 h of x' change, each out to R, so at most 4R / 2 = 0.6 of each axis: 0.36.
@pytest.mark.parametrize("kind, overrides, volume_bound", [
    ("rbf", {"lr": 1.0}, 0.36),
    ("grid", {"update": "average", "lr": 1.0}, 0.09),
    ("grid", {"update": "nlms", "lr": 1.0}, 0.09),
])
def test_local_architectures_satisfy_accuracy_and_local_support(kind, overrides, volume_bound):
    before, after, point, target = _single_update(kind, **overrides)
    report = desired_properties(before, after, point, target, domain=DOMAIN, rng=np.random.default_rng(0))
    assert report["accuracy"] < 1e-9 * target  # (i): exact with lr = 1
    assert report["accuracy_before"] > 1.0
    # (ii): the change is confined near x' (Monte-Carlo estimate, 4096 points).
    assert 0.0 < report["support_fraction"] <= volume_bound
    assert report["support_radius_mc"] < 0.75 * 2 * np.sqrt(5)


# Reach of one update in x1 (spacing 20 m): grid 2 spacings (changed nodes within one spacing of
# x', each moving the cells around it); RBF 2R = 3 spacings (centres within R, kernels out to R).
@pytest.mark.parametrize("kind, overrides, reach", [("rbf", {"lr": 1.0}, 60.0),
                                                    ("grid", {"update": "average", "lr": 1.0}, 40.0)])
def test_changes_beyond_the_reach_are_exactly_zero_for_local_architectures(kind, overrides, reach):
    before, after, point, target = _single_update(kind, **overrides)
    probe = uniform_features(np.random.default_rng(1), 4000)
    far = probe[np.abs(probe[:, 0] - point[0]) > reach]
    near = probe[np.abs(probe[:, 0] - point[0]) <= reach]
    np.testing.assert_array_equal(after.predict(far), before.predict(far))
    assert not np.array_equal(after.predict(near), before.predict(near))


def test_mlp_desired_properties_are_measured_and_not_local():
    before, after, point, target = _single_update("mlp")
    report = desired_properties(before, after, point, target, domain=DOMAIN, rng=np.random.default_rng(0))
    for key, value in report.items():
        assert np.isfinite(value), key
    assert report["accuracy"] < report["accuracy_before"]  # the update moved toward the target
    # An expansion approximator: tanh units respond everywhere, so the change is global.
    assert report["support_fraction"] > 0.5


def test_desired_properties_measure_overshoot_of_an_update():
    """A hand-built 'after' whose change bulges between x' and its support boundary."""
    point = np.array([0.0, 0.0, 0.0, 1.3, 1.1])

    def bump(r):
        # Change 10 at x' (r = 0), 0 from r = 0.4 on (r: normalised x1-x2 distance), peak ~45.
        s = np.minimum(r / 0.4, 1.0)
        return np.where(s < 1.0, 10.0 * (1.0 - s) + 40.0 * np.sin(np.pi * s), 0.0)

    class Bulged:
        def __init__(self, base):
            self.base = base

        def predict(self, features):
            distance = np.linalg.norm((features[:, :2] - point[:2]) / 100.0, axis=1)
            return self.base.predict(features) + bump(distance)

    before = make("grid", update="average")
    after = Bulged(before)
    report = desired_properties(before, after, point, float(before.predict(point)[0]) + 10.0,
                                domain=DOMAIN, rng=np.random.default_rng(0), n_segment_points=401)
    peak = bump(np.linspace(0.0, 0.4, 100001)).max()
    assert report["accuracy"] == pytest.approx(0.0, abs=1e-9)
    assert report["change_at_point"] == pytest.approx(10.0)
    assert report["change_overshoot"] == pytest.approx(peak - 10.0, rel=0.01)
    assert report["change_overshoot_relative"] == pytest.approx((peak - 10.0) / 10.0, rel=0.01)
    assert 0.0 < report["support_fraction"] < np.pi * 0.4 ** 2 / 4 + 0.02  # disc area / box area


def test_desired_properties_rejects_bad_point():
    approximator = make("grid")
    with pytest.raises(ShapeError):
        desired_properties(approximator, approximator, np.zeros((2, 5)), 1.0, domain=DOMAIN,
                           rng=np.random.default_rng(0))


def test_position_warp_round_trips_and_spends_resolution_near_the_origin():
    from selftrig_ros.core.dp.approximators.base import _Normaliser

    domain = Domain()
    warped = _Normaliser(domain, position_scale=2.0)
    features = np.array([[0.5, -3.0, 1.0, 1.0, 1.0], [-100.0, 100.0, -3.0, 0.2, 2.4]])
    np.testing.assert_allclose(warped.denormalise(warped.normalise(features)), features, atol=1e-9)
    assert np.abs(warped.normalise(features)).max() <= 1.0
    assert warped.normalise(features)[0, 0] > 8 * (0.5 / domain.x_half_width)  # ~10x finer at 0.5 m


# --------------------------------------------------------------------------------------------
# Quadratic far field plus a windowed residual (docs/vi_tradeoff.md item 8)
# --------------------------------------------------------------------------------------------

SMALL = Domain(x_half_width=4.0)
QUADRATIC_RESIDUAL = {"kind": "quadratic_residual", "hidden": 32, "window_radius": 1.2, "window_heading": 1.2,
                      "relative_scale": 2.0, "lr": 3e-3, "steps_per_fit": 50}


def _quadratic_residual(seed=0, **overrides):
    return make_approximator({**QUADRATIC_RESIDUAL, **overrides}, domain=SMALL, rng=np.random.default_rng(seed))


def _small_box_features(rng, n, near=0.5):
    """Half the rows within ``near`` m / rad of the origin, half anywhere in SMALL, reference (1, 1)."""
    half = np.where(rng.random(n) < 0.5, near, 1.0)
    x12 = rng.uniform(-1.0, 1.0, (n, 2)) * (half * SMALL.x_half_width ** (half == 1.0))[:, None]
    x3 = rng.uniform(-1.0, 1.0, n) * np.where(half == 1.0, np.pi, near)
    return np.column_stack([x12, x3, np.ones((n, 2))])


def _window_distance(features, radius=1.2, heading=1.2):
    return np.sqrt((features[:, 0] ** 2 + features[:, 1] ** 2) / radius ** 2
                   + 2.0 * (1.0 - np.cos(features[:, 2])) / heading ** 2)


def _trained_quadratic_residual(seed=3):
    """A model whose residual is non-zero: a few fits to a bowl with a dent at the origin."""
    rng = np.random.default_rng(seed)
    approximator = _quadratic_residual(seed)
    features = _small_box_features(rng, 512)
    approximator.fit_step(features, _dented_bowl(features))
    return approximator


def _dented_bowl(features):
    """A value-like target: a quadratic bowl plus a narrow dent at the origin that no quadratic holds."""
    x1, x2, x3 = features[:, 0], features[:, 1], features[:, 2]
    bowl = 1.2 + 0.1 * x1 + 0.8 * x1 ** 2 + 1.5 * x2 ** 2 + 0.6 * (1.0 - np.cos(x3)) + 0.3 * x2 * np.sin(x3)
    return bowl - 0.3 * np.exp(-(x1 ** 2 + x2 ** 2 + x3 ** 2) / (2 * 0.15 ** 2))


def test_quadratic_residual_far_field_is_exactly_the_quadratic():
    approximator = _trained_quadratic_residual()
    assert float(approximator.state_dict()["residual.output.weight"].abs().max()) > 0  # the residual was trained
    rng = np.random.default_rng(1)
    features = _small_box_features(rng, 4000)
    outside = _window_distance(features) >= 1.0
    inside = _window_distance(features) < 0.5
    assert outside.sum() > 500 and inside.sum() > 500
    values, quadratic = approximator.predict(features), approximator.quadratic(features)
    np.testing.assert_array_equal(values[outside], quadratic[outside])
    assert np.abs(values[inside] - quadratic[inside]).max() > 1e-3


def test_quadratic_residual_starts_as_its_quadratic_and_fit_quadratic_recovers_one():
    rng = np.random.default_rng(2)
    approximator = _quadratic_residual()
    features = _small_box_features(rng, 600)
    # Untrained: the residual's output weights are zero, so V = initial_value + |phi|^2.
    phi = np.column_stack([features[:, 0], features[:, 1], np.sin(features[:, 2]), 1.0 - np.cos(features[:, 2])])
    np.testing.assert_allclose(approximator.predict(features), (phi ** 2).sum(axis=1), rtol=0, atol=1e-12)
    factor = np.tril(0.3 * rng.normal(size=(4, 4))) + np.eye(4)  # well conditioned
    linear = rng.normal(size=4)
    target = 0.7 + phi @ linear + ((phi @ factor) ** 2).sum(axis=1)
    smallest = approximator.fit_quadratic(features, target)
    assert smallest > 0  # a PSD quadratic: the projection did nothing
    np.testing.assert_allclose(approximator.predict(features), target, rtol=1e-9, atol=1e-9)


def test_quadratic_residual_fit_resolves_what_the_quadratic_cannot():
    rng = np.random.default_rng(4)
    approximator = _quadratic_residual(seed=4, steps_per_fit=400, lr=1e-2)
    train = _small_box_features(rng, 2048, near=0.4)
    approximator.fit_quadratic(train, _dented_bowl(train))
    test = _small_box_features(rng, 2000, near=0.3)
    near = _window_distance(test) < 0.4
    quadratic_error = np.sqrt(np.mean((approximator.predict(test[near]) - _dented_bowl(test[near])) ** 2))
    approximator.fit_step(train, _dented_bowl(train))
    error = np.sqrt(np.mean((approximator.predict(test[near]) - _dented_bowl(test[near])) ** 2))
    # The dent (depth 0.3, width 0.15) is beyond any quadratic; the windowed residual takes most of it.
    assert quadratic_error > 0.05
    assert error < 0.35 * quadratic_error


def test_quadratic_residual_checkpoint_round_trip(tmp_path):
    from selftrig_ros.core.artifacts import load_checkpoint, save_checkpoint

    approximator = _trained_quadratic_residual()
    path = tmp_path / "value.pt"
    save_checkpoint(path, approximator, {"note": "test"})
    loaded, card = load_checkpoint(path)
    assert loaded.kind == "quadratic_residual" and card["approximator"] == approximator.config()
    assert loaded.config()["window_radius"] == 1.2 and loaded.config()["domain"]["x_half_width"] == 4.0
    probe = _small_box_features(np.random.default_rng(5), 1000)
    np.testing.assert_array_equal(loaded.predict(probe), approximator.predict(probe))


@pytest.mark.parametrize("key, value, match", [
    ("window_heading", 4.0, "window_heading"), ("window_radius", 0.0, "window_radius"),
    ("relative_scale", -1.0, "relative_scale"), ("steps_per_fit", 0, "steps_per_fit"),
    ("residual_scale", float("nan"), "residual_scale"), ("widow_radius", 1.0, "widow_radius"),
])
def test_quadratic_residual_settings_are_validated(key, value, match):
    with pytest.raises(ConfigError, match=match):
        _quadratic_residual(**{key: value})


def test_quadratic_residual_trains_inside_value_iteration():
    """The factory kind plugs into train_value_function (baseline V_lb + approximator)."""
    from selftrig_ros.core.problem import build_tau_max, load_problem
    from selftrig_ros.core.dp.value_iteration import TrainingConfig, train_value_function

    problem = load_problem("tradeoff", ["domain.x_half_width=4.0"])
    config = TrainingConfig(batch_size=64, max_steps=3, probe_states=50, evaluation_steps=1,
                            reference_points=((1.0, 1.0),), reference_spread=0.0,
                            approximator={**QUADRATIC_RESIDUAL, "steps_per_fit": 5})
    result = train_value_function(problem=problem, tau_max=build_tau_max(problem), config=config)
    assert result.steps == 3 and result.approximator.kind == "quadratic_residual"
    assert np.isfinite(result.bellman_residual["sup"])


def test_quadratic_residual_segments_hold_one_quadratic_each():
    """Rows use the quadratic of their nearest segment; fit_quadratic recovers each segment's own bowl."""
    rng = np.random.default_rng(6)
    approximator = _quadratic_residual(segments=[[1.0, 1.0], [2.0, 2.0]])
    features = _small_box_features(rng, 1200)
    features[600:, 3:] = [2.1, 1.9]  # nearest to (2, 2); the rest sit at (1, 1)
    phi = np.column_stack([features[:, 0], features[:, 1], np.sin(features[:, 2]), 1.0 - np.cos(features[:, 2])])
    target = np.where(np.arange(1200) < 600, 0.5 + 1.0 * (phi ** 2).sum(axis=1), 2.0 + 3.0 * phi[:, 1] ** 2)
    approximator.fit_quadratic(features, target)
    np.testing.assert_allclose(approximator.predict(features), target, rtol=1e-7, atol=1e-7)
    np.testing.assert_array_equal(approximator.segment_of(features), np.repeat([0, 1], 600))
    # One quadratic for both cannot hold two different bowls.
    single = _quadratic_residual()
    single.fit_quadratic(features, target)
    assert np.abs(single.predict(features) - target).max() > 0.1
    # A segment without rows keeps its quadratic; one with too few rows is refused, naming the counts.
    before = approximator.predict(features[600:])
    approximator.fit_quadratic(features[:600], target[:600] + 1.0)
    np.testing.assert_array_equal(approximator.predict(features[600:]), before)
    with pytest.raises(ShapeError, match="per segment"):
        approximator.fit_quadratic(features[590:620], target[590:620])


@pytest.mark.parametrize("segments, match", [
    ([[1.0]], "pairs"), ("1,1", "list"), ([[1.0, 1.0], [1.0, 1.0]], "distinct"), ([[1.0, float("inf")]], "segments"),
])
def test_quadratic_residual_segments_are_validated(segments, match):
    with pytest.raises(ConfigError, match=match):
        _quadratic_residual(segments=segments)


def test_quadratic_residual_with_segments_round_trips(tmp_path):
    from selftrig_ros.core.artifacts import load_checkpoint, save_checkpoint

    approximator = _quadratic_residual(segments=[[1.0, 1.0], [0.6, 0.15]])
    rng = np.random.default_rng(7)
    features = _small_box_features(rng, 512)
    features[256:, 3:] = [0.6, 0.15]
    approximator.fit_step(features, _dented_bowl(features) + features[:, 3])
    path = tmp_path / "value.pt"
    save_checkpoint(path, approximator, {"note": "test"})
    loaded, _card = load_checkpoint(path)
    assert loaded.config()["segments"] == [[1.0, 1.0], [0.6, 0.15]]
    np.testing.assert_array_equal(loaded.predict(features), approximator.predict(features))


def test_quadratic_residual_conditioned_on_the_sampling_cost_interpolates_its_knots_in_log_s():
    approximator = _quadratic_residual(sampling_cost_range=[1e-3, 1e3], cost_knots=3)  # knots at S = 1e-3, 1, 1e3
    rng = np.random.default_rng(8)
    base = _small_box_features(rng, 900)
    costs = np.repeat([1e-3, 1.0, 1e3], 300)
    features = np.column_stack([base, costs])
    phi = np.column_stack([base[:, 0], base[:, 1], np.sin(base[:, 2]), 1.0 - np.cos(base[:, 2])])
    level = np.log10(costs) / 3.0  # -1, 0, 1 at the knots
    target = 1.0 + level + (2.0 + level) * (phi ** 2).sum(axis=1)
    approximator.fit_quadratic(features, target)
    np.testing.assert_allclose(approximator.predict(features), target, rtol=1e-7, atol=1e-7)
    # Between the knots the quadratic is their interpolation in log S: at S = 10^1.5 halfway.
    between = np.column_stack([base[:5], np.full(5, 10 ** 1.5)])
    expected = 1.0 + 0.5 + 2.5 * (phi[:5] ** 2).sum(axis=1)
    np.testing.assert_allclose(approximator.predict(between), expected, rtol=1e-7, atol=1e-7)
    with pytest.raises(ShapeError):
        approximator.predict(base)  # a conditioned value needs the sixth column
    with pytest.raises(InvalidInputError, match="sampling cost"):
        approximator.predict(np.column_stack([base[:2], [0.0, 1.0]]))
    with pytest.raises(ConfigError, match="cost_knots"):
        _quadratic_residual(sampling_cost_range=[1e-3, 1e3], cost_knots=1)


def test_a_conditioned_quadratic_residual_trains_inside_value_iteration_and_binds_any_s():
    from selftrig_ros.core.problem import build_tau_max, load_problem
    from selftrig_ros.core.dp.value_iteration import SamplingCostConditionedValue, TrainingConfig, train_value_function

    problem = load_problem("tradeoff")
    config = TrainingConfig(batch_size=400, max_steps=3, probe_states=80, evaluation_steps=2,
                            evaluation_fit="least_squares", sampling_cost_range=(1e-3, 1e3), cost_groups=4,
                            reference_points=((1.0, 1.0),), reference_spread=0.0,
                            approximator={**QUADRATIC_RESIDUAL, "steps_per_fit": 5, "cost_knots": 2})
    result = train_value_function(problem=problem, tau_max=build_tau_max(problem), config=config)
    value = result.approximator
    assert isinstance(value, SamplingCostConditionedValue) and value.sampling_cost_range == (1e-3, 1e3)
    state = np.array([[0.0, 0.5, 0.0, 1.0, 1.0]])
    cheap, dear = (value.with_sampling_cost(cost).predict(state)[0] for cost in (1e-3, 1e3))
    assert np.isfinite(cheap) and dear > cheap  # the floor S / (1 - gamma^tau_max) alone grows with S


def test_reference_slopes_follow_a_bowl_that_moves_with_the_reference():
    """Coefficients affine in d = w_hat - segment: the least-squares warm start takes c's and b's
    slopes (the matrix's slope is in the solve, so they are unbiased), and fit_step learns the
    factor's slope."""
    rng = np.random.default_rng(9)
    features = _small_box_features(rng, 3000)
    offsets = rng.uniform(-0.3, 0.3, (3000, 2))
    features[:, 3:] = [1.0, 1.0] + offsets
    phi = np.column_stack([features[:, 0], features[:, 1], np.sin(features[:, 2]), 1.0 - np.cos(features[:, 2])])
    matrix = np.diag([1.0, 1.5, 0.6, 0.4]) + 0.2
    moving = 0.8 + offsets @ [0.5, -1.0] + phi @ [0.1, 0.0, 0.2, 0.0] + offsets[:, 0] * phi[:, 1]
    target = moving + np.einsum("ni,ij,nj->n", phi, matrix, phi)
    fixed = _quadratic_residual(segments=[[1.0, 1.0]])
    fixed.fit_quadratic(features, target)
    sloped = _quadratic_residual(segments=[[1.0, 1.0]], reference_slopes=True)
    sloped.fit_quadratic(features, target)
    assert np.abs(fixed.predict(features) - target).max() > 0.2  # a bowl fixed per segment cannot follow
    np.testing.assert_allclose(sloped.predict(features), target, rtol=1e-7, atol=1e-7)
    # A curvature that moves with the reference: the factor's slope is learned by fit_step.
    bowl = matrix[None] + offsets[:, 0, None, None] * np.diag([0.5, -0.3, 0.2, 0.1])
    curved = moving + np.einsum("ni,nij,nj->n", phi, bowl, phi)
    sloped = _quadratic_residual(segments=[[1.0, 1.0]], reference_slopes=True, steps_per_fit=300, lr=1e-2)
    sloped.fit_quadratic(features, curved)
    before = np.sqrt(np.mean((sloped.predict(features) - curved) ** 2))
    sloped.fit_step(features, curved)
    after = np.sqrt(np.mean((sloped.predict(features) - curved) ** 2))
    assert after < 0.5 * before, (before, after)
    assert float(sloped.state_dict()["quadratic.cholesky_slope"].abs().max()) > 1e-3


def test_tanh_layer_matches_numpy_tanh_to_a_few_ulp_and_saturates_without_warnings():
    from selftrig_ros.core.dp.approximators.base import tanh_layer

    rng = np.random.default_rng(4)
    z = rng.normal(size=(300, 5))
    weight_t = rng.normal(scale=60.0, size=(5, 40))  # pre-activations up to several hundred: exp overflows
    bias = rng.normal(size=40)
    output_weight = rng.normal(size=40)
    expected = np.tanh(z @ weight_t + bias) @ output_weight
    with np.errstate(all="raise"):
        got = tanh_layer(z, weight_t, bias, output_weight)
    assert np.abs(z @ weight_t + bias).max() > 354.0  # the overflow branch is exercised
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=16 * np.finfo(float).eps * np.abs(output_weight).sum())


def test_mlp_predict_equals_the_torch_forward_of_its_parameters():
    net = make("mlp", seed=3)
    train(net, np.random.default_rng(1), 3)
    probe = uniform_features(np.random.default_rng(2), 500)
    state = net.state_dict()
    z = torch.from_numpy(net._inputs(probe))
    hidden = torch.tanh(z @ state["hidden.weight"].T + state["hidden.bias"])
    raw = (hidden @ state["output.weight"].T + state["output.bias"])[:, 0].numpy()
    expected = net.settings.output_offset + net.settings.output_scale * raw
    np.testing.assert_allclose(net.predict(probe), expected, rtol=1e-12, atol=1e-12 * net.settings.output_scale)


# --------------------------------------------------------------------------------------------
# polynomial: linear in its coefficients (method lspi)
# --------------------------------------------------------------------------------------------

def _polynomial(**overrides):
    return make_approximator({"kind": "polynomial", **overrides}, domain=SMALL, rng=np.random.default_rng(0))


def test_polynomial_basis_holds_every_monomial_once_and_the_far_field_with_a_window():
    plain, windowed = _polynomial(degree=4), _polynomial(degree=4, window_radius=1.2)
    # Of the C(8, 4) = 70 monomials those with sin^2 x3 are dependent on others: 35 + 20 remain.
    assert plain.exponents.shape == (55, 4) and plain.global_terms == 0
    assert windowed.exponents.shape == (69, 4) and windowed.global_terms == 14
    assert len({tuple(e) for e in plain.exponents}) == 55 and plain.exponents.sum(axis=1).max() == 4
    assert plain.exponents[:, 2].max() == 1
    # ... and the rest are independent: a full-rank design on generic states.
    states = np.column_stack([np.random.default_rng(3).uniform(-1, 1, (500, 3)), np.ones((500, 2))])
    assert np.linalg.matrix_rank(windowed.basis(states)) == 69
    row = np.array([[0.3, -0.2, 0.5, 1.0, 1.0]])
    phi = np.array([0.3, -0.2, np.sin(0.5), 1.0 - np.cos(0.5)])
    np.testing.assert_allclose(plain.basis(row)[0], [np.prod(phi ** e) for e in plain.exponents], rtol=1e-12)


def test_polynomial_far_field_beyond_the_window_is_the_quadratic_alone():
    approximator = _polynomial(degree=4, window_radius=1.2, window_heading=1.2)
    rng = np.random.default_rng(1)
    approximator.set_coefficients(rng.standard_normal(approximator.exponents.shape[0]))
    far = np.column_stack([rng.uniform(1.3, 3.5, (50, 2)) * rng.choice([-1, 1], (50, 2)), rng.uniform(-3, 3, 50),
                           np.ones((50, 2))])
    design = approximator.basis(far)
    assert np.all(design[:, approximator.global_terms:] == 0.0)
    np.testing.assert_allclose(approximator.predict(far), design[:, :14] @ approximator.coefficients[:14], rtol=1e-12)


def test_polynomial_fit_step_is_the_least_squares_projection_scaled_by_the_step():
    approximator = _polynomial(degree=3, window_radius=0.0)
    rng = np.random.default_rng(2)
    truth = rng.standard_normal(approximator.exponents.shape[0])
    rows = np.column_stack([rng.uniform(-1, 1, (400, 3)), np.ones((400, 2))])
    targets = approximator.basis(rows) @ truth
    approximator.set_step_scale(0.25)
    approximator.fit_step(rows, targets)
    np.testing.assert_allclose(approximator.coefficients, 0.25 * truth, atol=1e-9)
    approximator.set_step_scale(1.0)
    loss = approximator.fit_step(rows, targets)
    assert loss > 0 and np.mean((approximator.predict(rows) - targets) ** 2) < 1e-18


@pytest.mark.parametrize("key, value, match", [
    ("degree", 0, "degree"), ("degree", 9, "degree must be <= 8"), ("window_radius", -1.0, "window_radius"),
    ("window_heading", 4.0, "window_heading"), ("initial_value", float("nan"), "initial_value"),
])
def test_polynomial_settings_are_validated(key, value, match):
    with pytest.raises((ConfigError, ConfigTypeError), match=match):
        _polynomial(**{key: value})
