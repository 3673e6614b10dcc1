"""Approximate value iteration: reproducibility, stopping rule, resume, CLI train/decide smoke."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ModelFileError
from selftrig_ros.core.stability.taumax import ConstantTauMax
from selftrig_ros.core.models import load_value_network
from selftrig_ros.core.dp.value_iteration import TrainingConfig, train_value_function

PROBLEM = ProblemConfig()
TAU_MAX = ConstantTauMax(problem=PROBLEM, value=0.5)
SMALL = dict(batch_size=32, max_steps=12, probe_states=64, properties_every=6, checkpoint_every=6)
GRID = {"kind": "grid", "points_per_axis": [5, 5, 5, 3, 3]}


def same_state(a, b):
    return all(torch.equal(a[k], b[k]) for k in a) and a.keys() == b.keys()


def test_seeded_training_runs_are_identical_and_seeds_matter():
    config = TrainingConfig(seed=3, **SMALL)
    first = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config)
    second = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config)
    other = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=dataclasses.replace(config, seed=4))
    assert same_state(first.approximator.state_dict(), second.approximator.state_dict())
    assert not same_state(first.approximator.state_dict(), other.approximator.state_dict())
    assert first.history == second.history


def test_stopping_rule_needs_patience_consecutive_small_changes():
    config = TrainingConfig(seed=0, epsilon=1e9, patience=4, **SMALL)
    result = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config)
    assert result.converged and result.steps == 4
    strict = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=dataclasses.replace(config, epsilon=1e-12))
    assert not strict.converged and strict.steps == SMALL["max_steps"]


def test_resume_continues_bit_identically_for_an_approximator_without_optimiser_state(tmp_path):
    config = TrainingConfig(seed=2, approximator=GRID, **SMALL)
    straight = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config)
    checkpoint = tmp_path / "state.pt"
    half = dataclasses.replace(config, max_steps=6)
    train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=half, checkpoint=checkpoint)
    # The stored configuration must match exactly: a changed budget is refused ...
    with pytest.raises(ModelFileError, match="different training configuration"):
        train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config, checkpoint=checkpoint, resume=True)
    # ... and an interrupted run with the same configuration continues where it stopped.
    interrupted = tmp_path / "interrupted.pt"
    with pytest.raises(Interrupted):
        train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config, checkpoint=interrupted,
                             progress=interrupt_after(6))
    resumed = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=config, checkpoint=interrupted, resume=True)
    assert resumed.steps == straight.steps
    assert same_state(resumed.approximator.state_dict(), straight.approximator.state_dict())


class Interrupted(Exception):
    pass


def interrupt_after(steps):
    def progress(step, change, loss):
        if step == steps:
            raise Interrupted
    return progress


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "selftrig_ros.cli", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def test_cli_train_quick_then_decide_prints_a_bounded_interval(tmp_path):
    trained = run_cli("train", "--quick", "--out", str(tmp_path), "--tau-max", "constant:0.5")
    assert trained.returncode == 0, trained.stderr
    card = json.loads((tmp_path / "value_net.json").read_text())
    assert card["steps"] == 30 and card["tau_max"]["name"] == "constant"
    assert not (tmp_path / "value_net.training.pt").exists()
    decided = run_cli("decide", "1", "-1", "0.3", "--ref", "1", "1", "--model", str(tmp_path / "value_net.pt"),
                      "--tau-max", "constant:0.5")
    assert decided.returncode == 0, decided.stderr
    values = {line.split("=")[0].strip(): float(line.split("=")[1].split()[0]) for line in decided.stdout.splitlines()[:3]}
    assert 0 < values["tau*"] <= values["tau_max"] == 0.5
    again = run_cli("train", "--quick", "--out", str(tmp_path), "--tau-max", "constant:0.5")
    assert again.returncode == 2 and "--force" in again.stderr and "Traceback" not in again.stderr


def test_a_network_trained_for_another_tau_max_is_refused(tmp_path):
    assert run_cli("train", "--quick", "--out", str(tmp_path), "--tau-max", "constant:0.5").returncode == 0
    with pytest.raises(ModelFileError, match="tau_max"):
        load_value_network(tmp_path / "value_net.pt", PROBLEM, ConstantTauMax(problem=PROBLEM, value=0.4))
    decided = run_cli("decide", "1", "-1", "0.3", "--ref", "1", "1", "--model", str(tmp_path / "value_net.pt"),
                      "--tau-max", "constant:0.4")
    assert decided.returncode == 2 and "Traceback" not in decided.stderr


def test_shipped_network_meets_the_stopping_rule_and_is_close_to_the_grid_optimum():
    """The rule alone can hold before V has converged (a fast step decay did, 20% off; see
    TrainingConfig.step_decay), so the shipped network is also held against the committed grid
    reference optimum on the (1, 1) segment (`selftrig optimum`, docs/results/optimum.json)."""
    from selftrig_ros.core.paths import default_models_dir
    from selftrig_ros.core.stability.taumax import make_tau_max

    reference = json.loads((Path(__file__).parents[1] / "docs" / "results" / "optimum.json").read_text())
    tau_max = make_tau_max("lmi", PROBLEM)
    value, card = load_value_network(default_models_dir() / "value_net.pt", PROBLEM, tau_max)
    assert card["converged"] and card["steps"] <= card["training"]["max_steps"]
    states = np.array(reference["states"])
    features = np.column_stack([states, np.tile(reference["segment"], (states.shape[0], 1))])
    optimum = np.array(reference["optimum"]["value"])
    gap = np.abs(value.predict(features) - optimum) / optimum
    assert gap.max() < 0.05, f"shipped value {100 * gap.max():.1f}% away from the grid optimum"


# ------------------------------------------------------------------ options for non-flat values


def _tiny(**options):
    base = dict(max_steps=4, batch_size=32, probe_states=32, approximator={"kind": "mlp", "output_scale": 5.0,
                                                                          "hidden": 8})
    return TrainingConfig(**(base | options))


def test_training_config_reads_presets_and_dotted_overrides_and_names_bad_keys():
    from selftrig_ros.core.errors import ConfigError
    from selftrig_ros.core.dp.value_iteration import training_config

    config = training_config({"max_steps": 7, "approximator": {"output_scale": 10.0}},
                             ["bellman.tau_grid=12", "sampling_cost_range=[0.001, 1000]", "double_estimator=true"])
    assert config.max_steps == 7 and config.bellman.tau_grid == 12 and isinstance(config.bellman.tau_grid, int)
    assert config.approximator["output_scale"] == 10.0 and config.approximator["position_scale"] == 2.0
    assert config.sampling_cost_range == (0.001, 1000.0) and config.double_estimator
    with pytest.raises(ConfigError, match="unknown training keys: nope"):
        training_config({}, ["nope=1"])
    with pytest.raises(ConfigError, match="sampling_cost_range"):
        training_config({}, ["sampling_cost_range=[5, 1]"])


@pytest.mark.parametrize("options", [dict(evaluation_steps=2), dict(evaluation_steps=1, improve_every=2),
                                     dict(evaluation_steps=1, double_estimator=True, fits_per_step=2),
                                     dict(near_heading=0.5, reference_points=((1.0, 1.0),), reference_spread=0.1)])
def test_training_options_run_and_keep_the_sampling_distribution(options):
    from selftrig_ros.core.dp.value_iteration import sample_states

    config = _tiny(**options)
    result = train_value_function(problem=PROBLEM, tau_max=ConstantTauMax(problem=PROBLEM, value=0.4), config=config)
    assert result.steps == 4 and np.isfinite(result.bellman_residual["sup"])
    states = sample_states(np.random.default_rng(0), 4000, PROBLEM, config)
    if "near_heading" in options:
        near = np.abs(states[:, :2]).max(axis=1) <= config.near_half_width
        assert np.mean(np.abs(states[near, 2]) <= 0.5) > 0.95
        assert np.all(np.abs(states[:, 3:] - 1.0) <= 0.1 + 1e-12)


def test_a_network_conditioned_on_the_sampling_cost_answers_for_any_s_in_its_range(tmp_path):
    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.errors import ConfigError, ModelFileError
    from selftrig_ros.core.dp.value_iteration import SamplingCostConditionedValue, model_card

    tau_max = ConstantTauMax(problem=PROBLEM, value=0.4)
    config = _tiny(sampling_cost_range=(1e-3, 1e3), cost_groups=2)
    result = train_value_function(problem=PROBLEM, tau_max=tau_max, config=config)
    value = result.approximator
    assert isinstance(value, SamplingCostConditionedValue)
    features = np.array([[0.2, -0.1, 0.05, 1.0, 1.0]])
    floor = 1.0 / (1.0 - PROBLEM.cost.gamma ** 0.4)
    low, high = value.with_sampling_cost(1.0), value.with_sampling_cost(100.0)
    # V = S V_lb1 + excess(x, w, S): the floor moves exactly with S, the excess stays of tracking size
    assert high.predict(features)[0] - low.predict(features)[0] == pytest.approx(
        99.0 * floor + value.inner.predict(np.c_[features, [[100.0]]])[0] - value.inner.predict(np.c_[features, [[1.0]]])[0])
    with pytest.raises(ConfigError, match=r"outside the range .*\[0.001, 1000\]"):
        value.with_sampling_cost(2e3)
    path = tmp_path / "conditioned.pt"
    save_checkpoint(path, value, model_card(problem=PROBLEM, tau_max=tau_max, config=config, result=result))
    loaded, card = load_value_network(path, dataclasses.replace(PROBLEM, cost=dataclasses.replace(
        PROBLEM.cost, sampling_cost=3.0)), tau_max)
    assert loaded.problem.cost.sampling_cost == 3.0 and card["training"]["sampling_cost_range"] == [0.001, 1000.0]
    with pytest.raises(ModelFileError, match="outside the range"):
        load_value_network(path, dataclasses.replace(PROBLEM, cost=dataclasses.replace(PROBLEM.cost,
                                                                                       sampling_cost=5e3)), tau_max)


def test_the_two_ways_of_choosing_target_intervals_are_exclusive():
    from selftrig_ros.core.errors import ConfigError

    with pytest.raises(ConfigError, match="improve_every and double_estimator"):
        _tiny(improve_every=2, double_estimator=True)


def test_sampling_boxes_draw_each_box_with_its_share_and_bounds():
    from selftrig_ros.core.dp.value_iteration import sample_states

    config = TrainingConfig(sampling_boxes=[[3, 0.4, 0.2], [1, 50.0, 3.14159]])
    features = sample_states(np.random.default_rng(0), 20000, PROBLEM, config)
    inner = (np.abs(features[:, :2]).max(axis=1) <= 0.4) & (np.abs(features[:, 2]) <= 0.2)
    # 3/4 of the rows from the inner box, plus the outer box's few rows that land inside it.
    assert 0.73 < inner.mean() < 0.77
    assert np.abs(features[:, :2]).max() <= 50.0 and np.abs(features[:, :2]).max() > 40.0
    clipped = sample_states(np.random.default_rng(0), 1000, PROBLEM,
                            TrainingConfig(sampling_boxes=[[1, 1e6, 1.0]]))
    assert np.abs(clipped[:, :2]).max() <= PROBLEM.domain.x_half_width  # boxes are cut to the domain


@pytest.mark.parametrize("overrides, match", [
    (["sampling_boxes=[[0, 1, 1]]"], "share > 0"), (["sampling_boxes=[[1, 1, 4]]"], "heading"),
    (["sampling_boxes=[[1, 1]]"], "sampling_boxes entry"), (["stopping=never"], "stopping"),
    (["interval_tolerance=0"], "interval_tolerance"), (["evaluation_fit=exact"], "evaluation_fit"),
    (["check_every=0"], "check_every"),
])
def test_new_training_fields_are_validated_by_name(overrides, match):
    from selftrig_ros.core.errors import ConfigError
    from selftrig_ros.core.dp.value_iteration import training_config

    with pytest.raises(ConfigError, match=match):
        training_config({}, overrides)


def test_greedy_interval_rule_stops_when_the_percentiles_settle_and_not_before():
    base = dict(SMALL, max_steps=60, stopping="greedy_intervals", check_every=5, patience=3, approximator=GRID)
    # Any move counts as settled: the first check has nothing to compare with, so the run stops
    # at the (1 + patience)-th check.
    loose = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=TrainingConfig(**base, interval_tolerance=0.999))
    assert loose.converged and loose.steps == 5 * (1 + 3)
    assert [row[0] for row in loose.history["intervals"]] == [5, 10, 15, 20]
    # A real tolerance: replaying the recorded checks says where the rule had to stop.
    run = train_value_function(problem=PROBLEM, tau_max=TAU_MAX, config=TrainingConfig(**base, interval_tolerance=0.05))
    checks = np.asarray(run.history["intervals"])
    moved = np.r_[np.inf, np.abs(np.diff(checks[:, 1:], axis=0)).max(axis=1)]
    streak = 0
    expected = None
    for step, move in zip(checks[:, 0], moved):
        streak = streak + 1 if move < 0.05 else 0
        if streak == 3:
            expected = int(step)
            break
    assert moved.max() > 0.05  # this run's percentiles did move: the rule had something to wait for
    assert run.steps == (expected or 60) and run.converged == (expected is not None)


def test_least_squares_evaluation_needs_a_quadratic_and_solves_the_tau_max_value():
    from selftrig_ros.core.errors import ConfigError
    from selftrig_ros.core.problem import build_tau_max, load_problem

    problem = load_problem("tradeoff")
    tau_max = build_tau_max(problem)
    approximator = {"kind": "quadratic_residual", "hidden": 8, "steps_per_fit": 2, "relative_scale": 2.0,
                    "segments": [[1.0, 1.0]]}
    config = TrainingConfig(batch_size=1024, max_steps=10, evaluation_steps=10, evaluation_fit="least_squares",
                            probe_states=50, reference_points=((1.0, 1.0),), reference_spread=0.0,
                            sampling_boxes=((0.6, 0.6, 0.6), (0.25, 1.5, 1.5), (0.15, 4.0, np.pi)),
                            approximator=approximator)
    origin = np.array([[0.0, 0.0, 0.0, 1.0, 1.0]])
    values = [train_value_function(problem=problem, tau_max=tau_max, config=dataclasses.replace(config, max_steps=steps))
              .approximator.predict(origin)[0] for steps in (5, 10)]
    # Exact solves of the tau_max evaluation climb from V_lb = 0.30 toward that policy's
    # Monte-Carlo value 2.245 +- 0.028 (docs/vi_tradeoff.md item 1), contracting by
    # gamma^tau_max = 0.967 per step: 0.30 + 1.95 (1 - 0.967^k) is 0.62 and 0.90 after 5 and 10.
    assert 0.45 < values[0] < values[1] < 1.2
    with pytest.raises(ConfigError, match="quadratic_residual"):
        train_value_function(problem=problem, tau_max=tau_max,
                             config=dataclasses.replace(config, approximator={"kind": "mlp"}, max_steps=1))


def test_shipped_tradeoff_network_trades_where_the_loop_lives():
    """models/value_net_tradeoff.pt (selftrig train --config tradeoff): near the origin, where the
    closed loop spends its time (|x1|, |x2|, |x3| <= 0.2), its greedy interval is neither tau_min
    (the failure of every earlier scheme, docs/vi_tradeoff.md items 4-7, 9) nor tau_max everywhere
    (the paper preset's answer): the optimum's tau/tau_max there is 0.47-0.58 at (1, 1), 0.38-0.47
    at (0.6, 0.15) and 0.65-1.00 at (2, 2) (README). Also for transmitted references off the
    nominal segment.

    Off the nominal reference it is weaker: at offsets of +-0.15 in both v_r and w_r up to 7% of
    these states get tau_min, at the +-0.3 corners of the reference box up to 30% (measured on 60
    states; docs/vi_tradeoff.md item 9), so the offsets are held to at most 10%."""
    from selftrig_ros.core.paths import default_models_dir
    from selftrig_ros.core.policies import AdpPolicy
    from selftrig_ros.core.problem import build_tau_max, load_problem

    problem = load_problem("tradeoff")
    tau_max = build_tau_max(problem)
    value, card = load_value_network(default_models_dir() / "value_net_tradeoff.pt", problem, tau_max)
    assert card["training"]["approximator"]["kind"] == "quadratic_residual"
    policy = AdpPolicy(problem=problem, tau_max=tau_max, value_fn=value.predict)
    rng = np.random.default_rng(0)
    states = rng.uniform(-0.2, 0.2, (60, 3))
    for segment, trades in (((1.0, 1.0), True), ((0.6, 0.15), True), ((2.0, 2.0), False)):
        for offset in ((0.0, 0.0), (0.15, 0.15), (0.15, -0.15), (-0.15, 0.15), (-0.15, -0.15)):
            w_hat = np.tile(np.add(segment, offset), (states.shape[0], 1))
            tau, _q, bound = policy.intervals(states, w_hat)
            ratio = tau / bound
            if offset == (0.0, 0.0):
                assert ratio.min() > 0.15, (segment, np.round(ratio, 2))
            else:
                assert np.mean(ratio < 0.15) <= 0.1, (segment, offset, np.round(ratio, 2))
            if trades:
                assert np.median(ratio) < 0.8, (segment, offset, np.round(ratio, 2))


LSPI = dict(method="lspi", stopping="greedy_intervals", batch_size=2048, probe_states=200, max_steps=3, patience=2,
            lspi_start_period=0.15, sampling_boxes=((0.5, 0.15, 0.15), (0.5, 0.6, 0.6)), reference_points=((1.0, 1.0),),
            reference_spread=0.0, approximator={"kind": "polynomial", "degree": 4, "window_radius": 0.0})


@pytest.mark.slow
def test_lspi_step_zero_is_the_exact_value_of_the_start_policy():
    """After one step the value is LSTD's evaluation of periodic 0.15 s (S = 0.001): at the case
    study's initial error it is that policy's Monte-Carlo cost (1.05 over 120 s on the segment
    model); a wrong discount, successor order or baseline is off by far more than 2%."""
    from selftrig_ros.core.dp import reference_optimum as ro
    from selftrig_ros.core.evaluation.simulation import CASE_STUDY_INITIAL_ERROR
    from selftrig_ros.core.problem import build_tau_max, load_problem

    problem = load_problem("tradeoff", ["cost.sampling_cost=0.001"])
    tau_max = build_tau_max(problem)
    result = train_value_function(problem=problem, tau_max=tau_max,
                                  config=TrainingConfig(**{**LSPI, "batch_size": 4096, "max_steps": 1}))
    value = float(result.approximator.predict(np.array([[*CASE_STUDY_INITIAL_ERROR, 1.0, 1.0]]))[0])
    run = ro.segment_closed_loop(problem, tau_max, np.array([1.0, 1.0]), ro.constant_intervals(0.15), episodes=20,
                                 seed=0)
    assert value == pytest.approx(float(run.cost.mean()), rel=0.02)
    assert result.steps == 1 and len(result.history["intervals"]) == 1


def test_lspi_stops_when_the_greedy_intervals_settle_and_needs_a_linear_basis():
    from selftrig_ros.core.errors import ConfigError
    from selftrig_ros.core.problem import build_tau_max, load_problem

    problem = load_problem("tradeoff", ["cost.sampling_cost=0.001"])
    tau_max = build_tau_max(problem)
    config = TrainingConfig(**{**LSPI, "interval_tolerance": 0.999, "approximator": {"kind": "polynomial", "degree": 2,
                                                                                    "window_radius": 0.0}})
    run = train_value_function(problem=problem, tau_max=tau_max, config=config)
    # Any move counts as settled: the first step has nothing to compare with, so the run stops at
    # the (1 + patience)-th step.
    assert run.converged and run.steps == 3 and [row[0] for row in run.history["intervals"]] == [1, 2, 3]
    with pytest.raises(ConfigError, match="linear in its coefficients"):
        train_value_function(problem=problem, tau_max=tau_max,
                             config=dataclasses.replace(config, approximator={"kind": "mlp"}, max_steps=1))
    for bad, match in (({"stopping": "value_change"}, "greedy_intervals"),
                       ({"sampling_cost_range": (0.01, 1.0)}, "one sampling cost"),
                       ({"method": "q_learning"}, "method"), ({"lspi_start_period": -1.0}, "lspi_start_period")):
        with pytest.raises(ConfigError, match=match):
            TrainingConfig(**{**LSPI, **bad})
