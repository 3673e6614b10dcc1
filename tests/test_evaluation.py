"""Monte-Carlo evaluation: confidence intervals, paired comparisons, tail estimate, the evaluate CLI."""

import dataclasses
import json
import math

import numpy as np
import pytest

from selftrig_ros.cli import main
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.evaluation.monte_carlo import (
    METRICS,
    RANDOM_INITIAL_ERROR_BOX,
    EvaluationReport,
    evaluate,
    summarise,
)
from selftrig_ros.core.estimation.particle_filter import FilterSettings
from selftrig_ros.core.policies import make_policy
from selftrig_ros.core.evaluation.simulation import EpisodeConfig

PROBLEM = ProblemConfig()
CONFIG = EpisodeConfig(filter=FilterSettings(n_particles=200))


def tau_max(w_hat):
    return 0.25 - 0.1 * np.tanh(np.asarray(w_hat)[:, 0] - 1.0)


def policies(*periods):
    chosen = {"tau_max": make_policy("tau_max", problem=PROBLEM, tau_max=tau_max)}
    for period in periods:
        chosen[f"periodic_{period:g}"] = make_policy("periodic", problem=PROBLEM, tau_max=tau_max, period=period)
    return chosen


def run(chosen, episodes, **options):
    options.setdefault("config", CONFIG)
    return evaluate(problem=PROBLEM, policies=chosen, episodes=episodes, seed=11, **options)


def test_summary_is_the_student_t_interval():
    samples = np.array([3.0, 5.0, 4.0, 6.0, 2.0, 5.0, 4.0, 3.0, 6.0, 2.0])
    summary = summarise(samples)
    std = math.sqrt(np.sum((samples - 4.0) ** 2) / 9)
    # t_{0.975, 9} = 2.2622 (tables).
    assert summary.mean == pytest.approx(4.0) and summary.std == pytest.approx(std)
    assert summary.half_width == pytest.approx(2.2622 * std / math.sqrt(10), rel=1e-4)
    assert summary.low < 4.0 < summary.high and summary.n == 10
    assert math.isnan(summarise([1.0]).half_width) and summarise([np.nan, 1.0, 3.0]).n == 2


def test_interval_shrinks_like_one_over_sqrt_n():
    rng = np.random.default_rng(0)
    small, large = summarise(rng.normal(size=100)), summarise(rng.normal(size=1600))
    assert small.half_width / large.half_width == pytest.approx(4.0, rel=0.15)
    # On the simulator: 4x the episodes, about half the interval (t quantile and std estimate vary).
    few, many = run(policies(), 8), run(policies(), 32)
    ratio = few.summary("tau_max", "discounted_cost").half_width / many.summary("tau_max", "discounted_cost").half_width
    assert 1.4 < ratio < 3.6
    # Common seeds: the 8 episodes are the first 8 of the 32.
    np.testing.assert_array_equal(few.metrics["tau_max"]["discounted_cost"], many.metrics["tau_max"]["discounted_cost"][:8])


def test_common_random_numbers_make_identical_policies_agree_exactly():
    chosen = policies(0.2) | {"copy_of_periodic": make_policy("periodic", problem=PROBLEM, tau_max=tau_max, period=0.2)}
    report = run(chosen, 4)
    for metric in METRICS:
        np.testing.assert_array_equal(report.metrics["periodic_0.2"][metric], report.metrics["copy_of_periodic"][metric])
    difference = report.paired_difference("periodic_0.2", "copy_of_periodic", "discounted_cost")
    assert difference.mean == 0.0 and difference.half_width == 0.0
    genuine = report.paired_difference("periodic_0.2", "tau_max", "discounted_cost")
    assert genuine.low > 0  # periodic at 0.2 s transmits more often than tau_max (~0.2-0.35 s) and pays for it


def test_report_numbers_json_and_table():
    report = run(policies(0.2), 3)
    document = report.to_dict()
    text = json.dumps(document, allow_nan=False)
    assert json.loads(text)["episodes"] == 3
    entry = document["policies"]["tau_max"]
    assert set(entry["summary"]) == set(METRICS)
    assert len(entry["episodes"]["discounted_cost"]) == 3
    assert entry["summary"]["transmissions"]["mean"] == pytest.approx(np.mean(report.metrics["tau_max"]["transmissions"]))
    assert entry["summary"]["mean_tau_ratio"]["mean"] == pytest.approx(1.0)
    pairs = document["paired_differences"]
    assert [(p["first"], p["second"]) for p in pairs] == [("tau_max", "periodic_0.2")]
    assert pairs[0]["discounted_cost"]["mean"] == pytest.approx(
        np.mean(report.metrics["tau_max"]["discounted_cost"] - report.metrics["periodic_0.2"]["discounted_cost"]))
    table = report.format_table()
    assert "tau_max" in table and "periodic_0.2" in table and "paired J difference" in table
    assert report.periodic == ("periodic_0.2",)
    assert document["matched_periodic"] is None  # no adp evaluated


def _report_with_transmissions(per_policy):
    metrics = {name: {metric: np.full(3, float(value)) for metric in METRICS} for name, value in per_policy.items()}
    return EvaluationReport(problem=PROBLEM, config=CONFIG, episodes=3, seed=0, initial="case", long_horizon=False,
                            tail_window=5.0, metrics=metrics, wall_time=dict.fromkeys(per_policy, 1.0),
                            periodic=tuple(name for name in per_policy if name.startswith("periodic")))


def test_matched_periodic_is_the_cheapest_one_transmitting_no_less_than_adp():
    report = _report_with_transmissions({"adp": 40, "periodic_0.1": 120, "periodic_0.2": 60, "periodic_0.5": 24})
    assert report.matched_periodic() == "periodic_0.2"
    assert report.to_dict()["matched_periodic"]["periodic"] == "periodic_0.2"
    assert "adp vs periodic_0.2" in report.format_table()
    assert _report_with_transmissions({"adp": 200, "periodic_0.1": 120}).matched_periodic() is None


def test_tail_estimate_makes_12_s_and_60_s_agree_on_the_infinite_horizon_cost():
    """Both estimate the same infinite-horizon cost; the 12 s cost alone misses ~half of it."""
    chosen = policies(0.2)
    short = run(chosen, 6)
    long = run(chosen, 6, long_horizon=True)
    assert long.config.horizon == 60.0 and long.long_horizon
    # Default windows: the last segment (2, 2) from 8.8 s, at most 10 s.
    assert short.tail_window == pytest.approx(3.2) and long.tail_window == 10.0
    for name in chosen:
        j_short = short.summary(name, "discounted_cost").mean
        total_short = short.summary(name, "infinite_horizon_estimate").mean
        total_long = long.summary(name, "infinite_horizon_estimate").mean
        assert total_short == pytest.approx(total_long, rel=0.03)
        assert j_short < 0.6 * total_long
        # At 60 s the tail is about gamma^60 / (1 - gamma^60) of the covered cost at a steady rate.
        tail_share = long.summary(name, "tail_estimate").mean / long.summary(name, "discounted_cost").mean
        assert 0.05 < tail_share < 0.12


def test_random_initial_errors_are_drawn_in_the_documented_box():
    report = run(policies(), 3, initial="random")
    assert report.config.initial_error_box == RANDOM_INITIAL_ERROR_BOX and report.initial == "random"
    case = run(policies(), 3)
    assert not np.allclose(report.metrics["tau_max"]["max_error"], case.metrics["tau_max"]["max_error"])


@pytest.mark.parametrize("options, match", [
    ({"episodes": 0}, "episodes"), ({"initial": "sideways"}, "initial"), ({"seed": -1}, "seed"),
    ({"tail_window": 0.0}, "tail_window"), ({"tail_window": math.nan}, "tail_window"),
])
def test_bad_evaluation_arguments(options, match):
    arguments = {"episodes": 2, "seed": 0} | options
    with pytest.raises(ConfigError, match=match):
        evaluate(problem=PROBLEM, policies=policies(), config=CONFIG, **arguments)


# ------------------------------------------------------------------------------------- CLI

CLI_FAST = ["--tau-max", "constant:0.3", "--particles", "200", "--no-progress"]


@pytest.fixture(autouse=True)
def no_shipped_models(tmp_path, monkeypatch):
    """The CLI tests must not depend on whether models/value_net.pt has been trained yet."""
    monkeypatch.setenv("SELFTRIG_MODELS_DIR", str(tmp_path / "no_models"))


def test_evaluate_cli_writes_json_and_prints_the_table(tmp_path, capsys):
    target = tmp_path / "new" / "dir" / "out.json"
    code = main(["evaluate", "--episodes", "3", "--policies", "adp,tau_max,periodic,event", "--periods", "0.1,0.3",
                 "--json", str(target), *CLI_FAST])
    captured = capsys.readouterr()
    assert code == 0
    assert "skipping adp" in captured.err and "no value network in" in captured.err
    for name in ("tau_max", "periodic_0.1", "periodic_0.3", "event"):
        assert name in captured.out
    document = json.loads(target.read_text())
    assert list(document["policies"]) == ["tau_max", "periodic_0.1", "periodic_0.3", "event"]
    assert document["episodes"] == 3 and document["tau_max"]["name"] == "constant"
    # Overwriting a report is fine.
    assert main(["evaluate", "--episodes", "2", "--policies", "tau_max", "--json", str(target), *CLI_FAST]) == 0
    assert list(json.loads(target.read_text())["policies"]) == ["tau_max"]


def test_evaluate_cli_includes_adp_when_a_model_is_given(tmp_path, capsys):
    from selftrig_ros.core.dp.approximators import make_approximator
    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.stability.taumax import make_tau_max
    from selftrig_ros.core.dp.value_iteration import expected_card

    approximator = make_approximator({"kind": "mlp", "hidden": 8}, domain=PROBLEM.domain, rng=np.random.default_rng(0))
    problem = dataclasses.replace(PROBLEM, tau_max="constant:0.3")  # the card records the problem's tau_max too
    provider = make_tau_max({"name": "constant", "value": 0.3}, problem)
    model = tmp_path / "net.pt"
    save_checkpoint(model, approximator, expected_card(problem, provider))
    target = tmp_path / "adp.json"
    code = main(["evaluate", "--episodes", "2", "--policies", "adp,periodic", "--periods", "0.1,0.3",
                 "--model", str(model), "--json", str(target), *CLI_FAST])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    document = json.loads(target.read_text())
    assert list(document["policies"]) == ["adp", "periodic_0.1", "periodic_0.3"]
    summary = document["policies"]["adp"]["summary"]["mean_tau_ratio"]["mean"]
    assert 0.0 < summary <= 1.0
    assert document["matched_periodic"]["reference"] == "adp"
    # A model trained for another tau_max is refused, with one line.
    code = main(["evaluate", "--episodes", "2", "--policies", "adp", "--model", str(model),
                 "--tau-max", "constant:0.2", "--particles", "200", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "tau_max" in err


def test_evaluate_cli_runs_a_constant_reference(tmp_path, capsys):
    target = tmp_path / "constant.json"
    assert main(["evaluate", "--episodes", "2", "--policies", "tau_max", "--reference", "2,2", "--json", str(target),
                 *CLI_FAST]) == 0
    assert "reference: (2, 2) from 0 s" in capsys.readouterr().out
    schedule = json.loads(target.read_text())["episode_config"]["schedule"]
    assert schedule == {"starts": [0.0], "velocities": [[2.0, 2.0]]}


def test_evaluate_cli_transmits_at_reference_changes(tmp_path, capsys):
    target = tmp_path / "switches.json"
    assert main(["evaluate", "--episodes", "2", "--policies", "tau_max", "--transmit-at-reference-changes",
                 "--json", str(target), *CLI_FAST]) == 0
    assert "a transmission at every switch" in capsys.readouterr().out
    assert json.loads(target.read_text())["episode_config"]["transmit_at_reference_changes"] is True


@pytest.mark.parametrize("arguments, needle", [
    (["--episodes", "0"], "--episodes"),
    (["--episodes", "many"], "'many'"),
    (["--policies", "tau_max,bogus"], "'bogus'"),
    (["--periods", "0.1,fast"], "'fast'"),
    (["--periods", "0.001"], "period"),
    (["--drop", "1.5"], "--drop"),
    (["--initial", "sideways"], "'sideways'"),
    (["--horizon", "20", "--long-horizon"], "not both"),
    (["--horizon", "12.005"], "multiple"),
    (["--tau-max", "constant:abc"], "'abc'"),
    (["--tau-max", "nonsense"], "nonsense"),
    (["--reference", "1"], "2 comma-separated values"),
    (["--periods", "0.3,0.3"], "twice"),
    (["--reference", "1,fast"], "'fast'"),
    (["--policies", "adp", "--model", "/nonexistent/net.pt"], "/nonexistent/net.pt"),
])
def test_bad_cli_arguments_exit_2_with_one_line(arguments, needle, capsys):
    code = main(["evaluate", "--episodes", "2", *CLI_FAST[:2], "--no-progress", *arguments])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("selftrig evaluate: error:") and needle in lines[0]
