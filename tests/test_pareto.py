"""The trade-off sweep against the grid optimum (core.evaluation.pareto), its figures and ``selftrig pareto``.

Tiny settings throughout (grid (9, 9, 8), 4 episodes of 60 s, a 6-step network): the whole module
runs in well under a minute on one core.
"""

import json
import math

import matplotlib.image
import numpy as np
import pytest
import torch

from selftrig_ros import plots
from selftrig_ros.cli import main as selftrig
from selftrig_ros.core.artifacts import save_checkpoint
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.evaluation.pareto import (ParetoConfig, event_intervals, horizon_tolerance, pareto_sweep,
                                      with_sampling_cost)
from selftrig_ros.core.policies import EventPolicy
from selftrig_ros.core.problem import build_tau_max, load_problem
from selftrig_ros.core.dp.grid import GridSpec
from selftrig_ros.core.dp.reference_optimum import segment_closed_loop
from selftrig_ros.core.dp.value_iteration import TrainingConfig, model_card, train_value_function

TINY_GRID = GridSpec(shape=(9, 9, 8), half_width=4.0, position_scale=0.3, heading_scale=2.0)
TINY_NET = TrainingConfig(max_steps=6, batch_size=64, probe_states=64, sampling_cost_range=(1e-3, 1e3), cost_groups=4,
                          approximator={"kind": "mlp", "output_scale": 10.0, "position_scale": 0.5})
S_VALUES = (1.0, 0.001, 0.1)  # sorted by the config
#: S from which the (9, 9, 8) optimum is not beaten by any baseline (see test_the_optimum_is_not_beaten).
CLAIM_FROM_S = 0.1


def sweep_config(**changes):
    settings = dict(s_values=S_VALUES, periods=(0.6, 0.05, 0.2), event_sigmas=(1.0, 0.1), episodes=4, horizon=60.0,
                    seed=3, grid=TINY_GRID)
    return ParetoConfig(**(settings | changes))


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def problem():
    return load_problem("tradeoff")


@pytest.fixture(scope="module")
def tau_max(problem):
    return build_tau_max(problem)


@pytest.fixture(scope="module")
def network(problem, tau_max):
    return train_value_function(problem=problem, tau_max=tau_max, config=TINY_NET)


@pytest.fixture(scope="module")
def sweep(problem, tau_max, network):
    return pareto_sweep(problem=problem, tau_max=tau_max, config=sweep_config(), network=network.approximator)


def assert_readable_png(path, min_width=600, min_height=400):
    assert path.is_file() and path.stat().st_size > 10_000
    image = matplotlib.image.imread(path)
    assert image.shape[1] >= min_width and image.shape[0] >= min_height
    rgb = image[..., :3]
    assert (rgb.min(axis=2) < 0.9).mean() > 0.01  # not a blank canvas with a title


def test_points_are_ordered_by_family_then_parameter(sweep):
    assert [p.family for p in sweep.points] == ["optimum"] * 3 + ["adp"] * 3 + ["tau_max"] + ["periodic"] * 3 + \
        ["event"] * 2
    assert [p.value for p in sweep.family("optimum")] == [0.001, 0.1, 1.0]
    assert [p.value for p in sweep.family("adp")] == [0.001, 0.1, 1.0]
    assert [p.value for p in sweep.family("periodic")] == [0.05, 0.2, 0.6]
    assert [p.label for p in sweep.family("event")] == ["event_sigma=0.1", "event_sigma=1"]
    assert [d["sampling_cost"] for d in sweep.paired] == [0.001, 0.1, 1.0]
    assert [d["sampling_cost"] for d in sweep.optimum_gap] == [0.001, 0.1, 1.0]
    assert len(sweep.solves) == 3 and all(s["converged"] for s in sweep.solves)
    assert [s["warm_started"] for s in sweep.solves] == [False, True, True]
    for point in sweep.points:
        assert point.transmission_rate.n == 4 and point.transmission_rate.mean > 0
        assert 0 < point.tau_ratio["p10"] <= point.tau_ratio["p50"] <= point.tau_ratio["p90"] <= 1.0 + 1e-12
    # Periodic baselines transmit at 1/T (tau_max = 0.83 s is above every period).
    rates = [p.transmission_rate.mean for p in sweep.family("periodic")]
    np.testing.assert_allclose(rates, [1 / 0.05, 1 / 0.2, 1 / 0.6], rtol=0.02)


def test_common_random_numbers_give_identical_baseline_rows(problem, tau_max, sweep):
    again = pareto_sweep(problem=problem, tau_max=tau_max, config=sweep_config(s_values=(1.0,)))
    for point in sweep.baselines():
        np.testing.assert_array_equal(again.runs[point.label].tracking_cost, sweep.runs[point.label].tracking_cost)
        assert again.point(point.label).transmission_rate == point.transmission_rate
    other = pareto_sweep(problem=problem, tau_max=tau_max, config=sweep_config(s_values=(1.0,), seed=4,
                                                                               periods=(0.2,), event_sigmas=(1.0,)))
    assert not np.array_equal(other.runs["periodic_T=0.2"].tracking_cost, sweep.runs["periodic_T=0.2"].tracking_cost)
    # The runs are the segment model's closed loop at the sweep's seed.
    direct = segment_closed_loop(problem, tau_max, (1.0, 1.0), lambda x: np.full(x.shape[0], 0.2), episodes=4,
                                 horizon=60.0, seed=3)
    np.testing.assert_array_equal(direct.cost_at(0.1), sweep.runs["periodic_T=0.2"].cost_at(0.1))


def test_total_costs_are_cost_at_of_the_runs(sweep):
    for point in sweep.baselines():
        assert point.total_cost_s == (0.001, 0.1, 1.0)
        run = sweep.runs[point.label]
        for s in point.total_cost_s:
            expected = run.tracking_cost + s * run.discounted_transmissions
            assert point.cost_at(s).mean == pytest.approx(float(np.mean(expected)), rel=1e-12)
    for family in ("optimum", "adp"):
        for point in sweep.family(family):
            run = sweep.runs[point.label]
            assert point.total_cost_s == (point.value,)
            # Run with the problem at its own S: the recorded cost is cost_at(S).
            np.testing.assert_allclose(run.cost, run.cost_at(point.value), rtol=1e-12)
            assert point.total_cost[0].mean == pytest.approx(float(np.mean(run.cost)), rel=1e-12)
    for entry in sweep.paired:
        s = entry["sampling_cost"]
        difference = sweep.point(f"adp_S={s:g}").cost_at(s).mean - sweep.point(f"optimum_S={s:g}").cost_at(s).mean
        assert entry["total_cost"]["mean"] == pytest.approx(difference, rel=1e-9, abs=1e-12)
    with pytest.raises(ConfigError, match="S=7"):
        sweep.point("tau_max").cost_at(7.0)


def test_the_optimum_is_not_beaten(sweep, problem):
    """The grid optimum's J at S is no larger than any baseline's, within the paired 95 % CI.

    Paired per episode on common random numbers, up to one transmission at the horizon
    (S gamma^T, core.evaluation.pareto.horizon_tolerance). Checked for S >= 0.1 on the (9, 9, 8) grid:
    below, tracking dominates and the coarse grid does not resolve the errors of a few
    centimetres that decide tau there (measured, 8 episodes of 30 s: at S = 0.01 the optimum
    is 0.15 +- 0.09 above periodic 0.4 s on (9, 9, 8), 0.07 +- 0.05 on (13, 13, 12) and
    0.02 +- 0.03 on (17, 17, 16)), so at S = 0.001 it is checked against tau_max only.
    """
    for s in sweep.config.s_values:
        optimum = sweep.runs[f"optimum_S={s:g}"]
        tolerance = horizon_tolerance(problem, sweep.config.horizon, s)
        baselines = sweep.baselines() if s >= CLAIM_FROM_S else (sweep.point("tau_max"),)
        for point in baselines:
            difference = optimum.cost_at(s) - sweep.runs[point.label].cost_at(s)
            half = 1.96 * difference.std(ddof=1) / math.sqrt(difference.size)
            assert difference.mean() <= half + tolerance, (s, point.label, difference.mean(), half)
    gap = {g["sampling_cost"]: g for g in sweep.optimum_gap}
    assert gap[1.0]["best_baseline"] == "tau_max"  # S large: never sample early
    assert gap[0.001]["best_baseline"].startswith(("periodic", "event"))  # S small: sample faster


def test_the_optimum_samples_less_as_s_grows(sweep):
    rates = [p.transmission_rate.mean for p in sweep.family("optimum")]
    assert rates[0] > rates[-1]
    medians = sweep.tau_ratio_by_s("optimum")["p50"]
    assert medians[0] < medians[-1] == pytest.approx(1.0)


def test_event_intervals_are_the_policys_decisions(problem, tau_max):
    rng = np.random.default_rng(0)
    states = rng.uniform(-1.0, 1.0, (40, 3)) * np.array([1.0, 1.0, 2.0])
    states[:4] *= 1e-3  # near the origin the rule never fires: tau_max
    w_hat = np.tile([1.0, 1.0], (40, 1))
    w_hat[::3] = (2.0, 0.5)  # rows with another tau_max
    for sigma in (0.1, 1.0):
        policy = EventPolicy(problem=problem, tau_max=tau_max, sigma=sigma, epsilon=0.05)
        expected = [policy.decide(x, w).tau for x, w in zip(states, w_hat)]
        np.testing.assert_array_equal(event_intervals(policy, problem, tau_max, states, w_hat), expected)


def test_result_is_json_able(sweep):
    document = json.loads(json.dumps(sweep.to_dict(), allow_nan=False))
    assert [p["label"] for p in document["points"]][:3] == ["optimum_S=0.001", "optimum_S=0.1", "optimum_S=1"]
    assert document["tau_over_tau_max_by_s"]["adp"]["s"] == [0.001, 0.1, 1.0]
    assert document["adp_minus_optimum"][0]["total_cost"]["n"] == 4
    assert document["network"]["sampling_cost_range"] == [0.001, 1000.0]
    assert document["case_study"] is None


def test_figures_are_written(sweep, tmp_path):
    assert_readable_png(plots.plot_pareto(sweep, path=tmp_path / "fig" / "pareto.png"))
    assert_readable_png(plots.plot_pareto_tau(sweep, path=tmp_path / "pareto_tau.png"))
    with pytest.raises(ValueError, match="ParetoResult"):
        plots.plot_pareto(None, path=tmp_path / "x.png")


def test_case_study_part(problem, tau_max, network):
    result = pareto_sweep(problem=problem, tau_max=tau_max, network=network.approximator,
                          config=sweep_config(s_values=(0.1, 1.0), periods=(0.2,), event_sigmas=(1.0,), episodes=2,
                                              horizon=10.0, case_study_episodes=2))
    rows = {row["policy"]: row for row in result.case_study["policies"]}
    assert list(rows) == ["adp_S=0.1", "adp_S=1", "tau_max", "periodic_T=0.2", "event_sigma=1"]
    assert [c["sampling_cost"] for c in rows["adp_S=1"]["total_cost"]] == [1.0]
    assert [c["sampling_cost"] for c in rows["tau_max"]["total_cost"]] == [0.1, 1.0]
    # J = tracking + S n: linear in S with the same trajectories.
    low, high = (c["mean"] for c in rows["periodic_T=0.2"]["total_cost"])
    assert high > low > rows["periodic_T=0.2"]["tracking_cost"]["mean"]
    json.dumps(result.to_dict(), allow_nan=False)


def test_config_and_network_are_checked(problem, tau_max, network):
    with pytest.raises(ConfigError, match="s_values"):
        ParetoConfig(s_values=(0.1, 0.1))
    with pytest.raises(ConfigError, match="s_values"):
        ParetoConfig(s_values=(0.0,))
    with pytest.raises(ConfigError, match="episodes"):
        ParetoConfig(episodes=1)
    with pytest.raises(ConfigError, match="w_hat"):
        ParetoConfig(w_hat=(1.0,))
    with pytest.raises(ConfigError, match="S=2000"):
        pareto_sweep(problem=problem, tau_max=tau_max, network=network.approximator,
                     config=sweep_config(s_values=(0.1, 2000.0)))
    single = train_value_function(problem=with_sampling_cost(problem, 0.1), tau_max=tau_max,
                                  config=TrainingConfig(max_steps=1, batch_size=16, probe_states=16)).approximator
    with pytest.raises(ConfigError, match="conditioned on the sampling cost"):
        pareto_sweep(problem=problem, tau_max=tau_max, network=single, config=sweep_config())


@pytest.fixture(scope="module")
def model_path(problem, tau_max, network, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "value_net_s.pt"
    save_checkpoint(path, network.approximator,
                    model_card(problem=problem, tau_max=tau_max, config=TINY_NET, result=network))
    return path


def test_pareto_command_writes_json_and_figures(model_path, tmp_path, capsys):
    json_path, figure = tmp_path / "out" / "pareto.json", tmp_path / "out" / "pareto.png"
    code = selftrig(["pareto", "--model", str(model_path), "--s-values", "1,0.1", "--episodes", "2", "--horizon", "20",
                     "--grid", "5,5,4", "--periods", "0.2", "--sigmas", "1", "--json", str(json_path),
                     "--figure", str(figure), "--config", "tradeoff"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert_readable_png(figure)
    assert_readable_png(tmp_path / "out" / "pareto_tau.png")
    document = json.loads(json_path.read_text())
    assert [p["label"] for p in document["points"]] == ["optimum_S=0.1", "optimum_S=1", "adp_S=0.1", "adp_S=1",
                                                        "tau_max", "periodic_T=0.2", "event_sigma=1"]
    assert document["config"]["grid"]["shape"] == [5, 5, 4] and document["config"]["episodes"] == 2
    assert "optimum_S=0.1" in captured.out and str(json_path) in captured.out


@pytest.mark.parametrize("argv, named", [
    (["--s-values", "0.1,abc"], "'abc'"),
    (["--s-values", "0.1,-1"], "-1"),
    (["--s-values", "0.1,5000"], "5000"),
    (["--grid", "5,5"], "'5,5'"),
    (["--grid", "5,x,4"], "'5,x,4'"),
    (["--episodes", "1"], "--episodes"),
    (["--periods", "0"], "--periods"),
])
def test_pareto_command_bad_values_are_one_line_errors(model_path, tmp_path, capsys, argv, named):
    code = selftrig(["pareto", "--model", str(model_path), "--json", str(tmp_path / "p.json"),
                     "--figure", str(tmp_path / "p.png"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("selftrig pareto: error:") and named in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_pareto_command_with_a_missing_model_is_a_user_error(tmp_path, capsys):
    assert selftrig(["pareto", "--model", str(tmp_path / "none.pt"), "--s-values", "0.1"]) == 2
    assert "none.pt" in capsys.readouterr().err
