"""The problem as configuration: presets, --config/--set, the tau_max spec, model cards, nodes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from selftrig_ros.cli import SUBCOMMANDS, build_parser, main
from selftrig_ros.core.config import (CostParams, Domain, ProblemConfig, TauMaxSpec, from_mapping,
                                      parse_tau_max_spec)
from selftrig_ros.core.errors import ConfigError, ModelFileError
from selftrig_ros.core.paths import VALUE_NET_FILE, default_problems_dir, default_value_net_path
from selftrig_ros.core.problem import (check_node_parameters, dump_problem, load_problem, parse_override,
                                       preset_names, split_overrides)

DOMAIN_ID = 86
TRADEOFF = ProblemConfig(cost=CostParams(q=(1.0, 1.0, 1.0), r=(0.01, 0.01), sampling_cost=0.01, gamma=0.96,
                                         discounting="smdp"),
                         domain=Domain(x_half_width=4.0), tau_max=TauMaxSpec(name="lmi"))


# ------------------------------------------------------------------ presets and files


def test_presets_load_and_equal_the_expected_dataclasses():
    assert {"paper", "tradeoff"} <= set(preset_names())
    assert load_problem("paper") == ProblemConfig()
    assert load_problem() == load_problem(None) == ProblemConfig()
    assert load_problem("tradeoff") == TRADEOFF
    assert load_problem(default_problems_dir() / "tradeoff.yaml") == TRADEOFF


def test_paper_preset_writes_out_every_field_with_the_papers_values():
    written = yaml.safe_load((default_problems_dir() / "paper.yaml").read_text())

    def keys(mapping, prefix=""):
        return {f"{prefix}{k}" for k in mapping} | {
            key for k, v in mapping.items() if isinstance(v, dict) for key in keys(v, f"{prefix}{k}.")}

    expected = keys(ProblemConfig().to_dict()) - {"tau_max.name", "tau_max.value"}  # written as `tau_max: lmi`
    assert keys(written) == expected
    paper = ProblemConfig()
    assert (paper.cost.q, paper.cost.r, paper.cost.sampling_cost, paper.cost.gamma) == ((0.1,) * 3, (0.1,) * 2, 15.0, 0.96)
    assert (paper.cost.discounting, paper.tau_min, paper.domain.x_half_width) == ("smdp", 0.01, 100.0)
    assert paper.tau_max == TauMaxSpec(name="lmi", value=None)


def test_a_partial_file_keeps_the_papers_values_and_a_dump_round_trips(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("cost:\n  sampling_cost: 2.5\ntau_max: constant:0.4\n")
    problem = load_problem(str(path))
    assert problem == dataclasses.replace(ProblemConfig(), cost=CostParams(sampling_cost=2.5),
                                          tau_max=TauMaxSpec(name="constant", value=0.4))
    again = tmp_path / "again.yaml"
    again.write_text(dump_problem(problem))
    assert load_problem(again) == problem


@pytest.mark.parametrize("source, needle", [
    ("nonsense", "'nonsense'"),
    ("/nowhere/problem.yaml", "/nowhere/problem.yaml"),
])
def test_unknown_sources_are_refused_by_name(source, needle):
    with pytest.raises(ConfigError, match=needle) as info:
        load_problem(source)
    if source == "nonsense":
        assert "paper" in str(info.value) and "tradeoff" in str(info.value)


def test_bad_files_are_refused_naming_the_key_or_value(tmp_path):
    cases = {"list.yaml": ("- 1\n- 2\n", "mapping"), "keys.yaml": ("cost:\n  sampling: 1\n", "sampling"),
             "value.yaml": ("cost:\n  gamma: 1.5\n", "1.5"), "yaml.yaml": ("cost: [\n", "not valid YAML")}
    for name, (text, needle) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ConfigError, match=needle):
            load_problem(str(tmp_path / name))


# ------------------------------------------------------------------ --set and the tau_max spec


def test_overrides_set_nested_fields_lists_and_the_tau_max_spec():
    problem = load_problem("paper", ["cost.sampling_cost=0.01", "cost.q=[1,1,1]", "tau_min=0.02",
                                     "tau_max=constant:0.5", "domain.v_r_range=[0.1, 2.5]"])
    assert problem.cost.sampling_cost == 0.01 and problem.cost.q == (1.0, 1.0, 1.0)
    assert problem.tau_min == 0.02 and problem.tau_max == TauMaxSpec(name="constant", value=0.5)
    assert problem.domain.v_r_range == (0.1, 2.5)
    assert load_problem("tradeoff", ["cost.sampling_cost=15"]).cost.sampling_cost == 15.0
    assert parse_override("cost.q=[1, 2, 3]") == (("cost", "q"), [1, 2, 3])
    assert split_overrides(" tau_max=mati ;cost.gamma=0.9; ") == ["tau_max=mati", "cost.gamma=0.9"]


@pytest.mark.parametrize("override, needles", [
    ("cost.sampling=1", ["'cost.sampling'", "sampling_cost", "discounting"]),
    ("costs.q=[1,1,1]", ["'costs.q'", "gains, cost, noise, domain, tau_min, tau_max"]),
    ("tau_min.x=1", ["'tau_min.x'"]),
    ("cost.sampling_cost=abc", ["sampling_cost", "abc"]),
    ("cost.q=[1,1]", ["cost.q", "[1, 1]"]),
    ("cost.gamma=1.5", ["cost.gamma", "1.5"]),
    ("tau_min=-1", ["tau_min", "-1"]),
    ("tau_max=bogus", ["tau_max", "bogus"]),
    ("tau_max=constant:0.001", ["constant:0.001", "tau_min"]),
    ("cost.sampling_cost", ["KEY=VALUE"]),
])
def test_bad_overrides_are_config_errors_naming_the_key_and_value(override, needles):
    with pytest.raises(ConfigError) as info:
        load_problem("paper", [override])
    for needle in needles:
        assert needle in str(info.value), (needle, str(info.value))


def test_one_parser_of_the_tau_max_text_form():
    assert parse_tau_max_spec("lmi") == TauMaxSpec() and parse_tau_max_spec("mati") == TauMaxSpec(name="mati")
    assert parse_tau_max_spec("constant:0.5") == TauMaxSpec(name="constant", value=0.5)
    assert parse_tau_max_spec("constant:0.5").text() == "constant:0.5"
    assert parse_tau_max_spec("constant:0.5").provider_spec() == {"name": "constant", "value": 0.5}
    assert parse_tau_max_spec("lmi").provider_spec() == "lmi"
    for text in ("bogus", "constant", "constant:abc", "constant:inf", "constant:-1", "lmi:0.3"):
        with pytest.raises(ConfigError, match=repr(text).replace("(", r"\(")):
            parse_tau_max_spec(text)
    assert from_mapping(ProblemConfig, {"tau_max": {"name": "constant", "value": 0.4}}).tau_max.value == 0.4
    assert ProblemConfig().to_dict()["tau_max"] == {"name": "lmi", "value": None}


# ------------------------------------------------------------------ the subcommands

REQUIRED = {"decide": ["1", "2", "3", "--ref", "1", "1"], "figures": ["--out", "unused"], "report": ["unused-bag"]}
PROBLEM_COMMANDS = ("train", "decide", "evaluate", "figures", "pareto", "finetune", "optimum", "graph", "demo",
                    "report")


@pytest.mark.parametrize("command", PROBLEM_COMMANDS)
def test_every_problem_subcommand_accepts_config_and_set(command):
    assert command in SUBCOMMANDS
    argv = [command, *REQUIRED.get(command, []), "--config", "tradeoff", "--set", "cost.q=[1,1,1]",
            "--set", "cost.sampling_cost=0.01"]
    args = build_parser(only=command).parse_args(argv)
    assert args.config == "tradeoff" and args.set == ["cost.q=[1,1,1]", "cost.sampling_cost=0.01"]


@pytest.mark.parametrize("command", PROBLEM_COMMANDS)
def test_bad_config_is_one_error_line_and_exit_2(command, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written; if it were, not into the checkout
    code = main([command, *REQUIRED.get(command, []), "--config", "tradeoff", "--set", "cost.gamma=7"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"selftrig {command}: error:") and "cost.gamma" in err[0] and "7" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_tau_max_option_is_a_shorthand_for_set_tau_max(capsys):
    from selftrig_ros.cli.options import problem_from_args

    args = build_parser(only="evaluate").parse_args(["evaluate", "--set", "tau_max=mati", "--tau-max", "constant:0.4"])
    assert problem_from_args(args).tau_max == TauMaxSpec(name="constant", value=0.4)
    train = build_parser(only="train")._subparsers._group_actions[0].choices["train"]
    assert "shorthand for --set tau_max=SPEC" in " ".join(train.format_help().split())
    code = main(["evaluate", "--tau-max", "constant:abc", "--episodes", "1"])
    assert code == 2 and "'abc'" in capsys.readouterr().err


def test_evaluate_runs_on_the_tradeoff_preset(tmp_path, capsys):
    import json

    target = tmp_path / "report.json"
    code = main(["evaluate", "--config", "tradeoff", "--tau-max", "constant:0.3", "--policies", "tau_max",
                 "--episodes", "1", "--particles", "100", "--no-progress", "--json", str(target)])
    assert code == 0, capsys.readouterr().err
    document = json.loads(target.read_text())
    assert document["problem"]["cost"]["sampling_cost"] == 0.01 and document["problem"]["domain"]["x_half_width"] == 4.0


def test_graph_hands_the_resolved_problem_to_the_nodes(tmp_path):
    from selftrig_ros.cli.graph import problem_parameters

    parser = build_parser(only="graph")
    assert problem_parameters(parser.parse_args(["graph"]), tmp_path) == {}
    args = parser.parse_args(["graph", "--config", "tradeoff", "--set", "noise.nu_half_width=[0.1,0.1,0.1]",
                              "--tau-max", "mati"])
    overrides = problem_parameters(args, tmp_path)
    path = overrides["trigger_controller"]["problem"]
    assert overrides["particle_filter"]["problem"] == path and overrides["plant_sim"]["nu_half_width"] == [0.1] * 3
    assert load_problem(path) == dataclasses.replace(TRADEOFF, tau_max=TauMaxSpec(name="mati"),
                                                     noise=dataclasses.replace(TRADEOFF.noise, nu_half_width=(0.1,) * 3))


# ------------------------------------------------------------------ model cards


def _save_network(path, problem, tau_max):
    from selftrig_ros.core.dp.approximators import make_approximator
    from selftrig_ros.core.artifacts import save_checkpoint
    from selftrig_ros.core.dp.value_iteration import expected_card

    approximator = make_approximator({"kind": "mlp", "hidden": 8}, domain=problem.domain, rng=np.random.default_rng(0))
    save_checkpoint(path, approximator, expected_card(problem, tau_max))


def test_cards_record_the_problem_and_a_mismatch_names_the_first_differing_field(tmp_path):
    from selftrig_ros.core.models import load_value_network
    from selftrig_ros.core.problem import build_tau_max

    problem = load_problem("paper", ["tau_max=constant:0.5"])
    tau_max = build_tau_max(problem)
    path = tmp_path / VALUE_NET_FILE
    _save_network(path, problem, tau_max)
    card = yaml.safe_load(path.with_suffix(".json").read_text())
    assert card["problem"]["tau_max"] == {"name": "constant", "value": 0.5}
    assert card["problem"]["cost"]["sampling_cost"] == 15.0
    value, _ = load_value_network(path, problem)
    assert np.isfinite(value.predict(np.array([[0.1, 0.2, 0.0, 1.0, 1.0]]))).all()

    cheap = load_problem("paper", ["tau_max=constant:0.5", "cost.sampling_cost=0.01"])
    with pytest.raises(ModelFileError, match=r"problem\.cost\.sampling_cost: card 15\.0, expected 0\.01"):
        load_value_network(path, cheap)
    load_value_network(path, cheap, ignore={"problem.cost.sampling_cost"})  # e.g. an S-conditioned network
    with pytest.raises(ModelFileError, match=r"problem\.tau_max\.value: card 0\.5, expected 0\.4"):
        load_value_network(path, load_problem("paper", ["tau_max=constant:0.4"]))
    assert default_value_net_path().name == VALUE_NET_FILE


# ------------------------------------------------------------------ nodes


def test_node_parameters_that_disagree_with_the_problem_are_refused_by_name():
    from selftrig_ros.core.problem import NODE_PARAMETERS

    assert set(NODE_PARAMETERS) == {"k1", "k2", "k3", "tau_min", "e_w_half_width", "nu_half_width", "tau_max",
                                    "tau_max_value"}
    paper = ProblemConfig()
    check_node_parameters(paper, {"k1": 1.5, "nu_half_width": [0.15, 0.15, 0.15], "tau_max": "lmi"}, source="paper")
    with pytest.raises(ConfigError, match=r"parameter k1=2\.0 disagrees with the problem 'paper': gains\.k1 = 1\.5"):
        check_node_parameters(paper, {"k1": 2.0}, source="paper")
    with pytest.raises(ConfigError, match=r"tau_max='mati'.*tau_max = lmi"):
        check_node_parameters(paper, {"tau_max": "mati"}, source="paper")
    with pytest.raises(ConfigError, match=r"tau_max_value=0\.25.*tau_max = constant:0\.3"):
        check_node_parameters(load_problem("paper", ["tau_max=constant:0.3"]), {"tau_max_value": 0.25}, source="x")


def test_node_parameter_dataclasses_build_their_problem_from_problem_and_problem_set(tmp_path):
    pytest.importorskip("rclpy")
    from selftrig_ros.nodes.particle_filter import FilterParams
    from selftrig_ros.nodes.trigger_controller import ControllerParams

    assert ControllerParams().problem_config() == ProblemConfig() == FilterParams().problem_config()
    assert ControllerParams(problem="tradeoff").problem_config() == TRADEOFF
    cfg = ControllerParams(problem_set="tau_max=constant:0.25", tau_max="constant", tau_max_value=0.25)
    assert cfg.problem_config().tau_max == TauMaxSpec(name="constant", value=0.25)
    with pytest.raises(ConfigError, match="parameter tau_max='mati'"):
        ControllerParams(tau_max="mati").problem_config()
    with pytest.raises(ConfigError, match=r"parameter nu_half_width=\(0\.1, 0\.1, 0\.1\)"):
        FilterParams(nu_half_width=(0.1, 0.1, 0.1)).problem_config()
    # Explicit = given, even when equal to the declared default: k1=1.5 against a problem with k1=2.
    path = tmp_path / "k1.yaml"
    path.write_text("gains: {k1: 2.0}\n")
    assert ControllerParams(problem=str(path)).problem_config().gains.k1 == 2.0
    with pytest.raises(ConfigError, match=r"parameter k1=1\.5 disagrees .* gains\.k1 = 2\.0"):
        ControllerParams(problem=str(path)).problem_config(explicit={"k1"})


def test_nodes_refuse_to_start_on_a_disagreement_and_use_the_problem_otherwise(tmp_path):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from rosutil import private_context

    from selftrig_ros.nodes.parameters import ParameterError
    from selftrig_ros.nodes.particle_filter import ParticleFilterNode
    from selftrig_ros.nodes.trigger_controller import TriggerController

    path = tmp_path / "gains.yaml"
    path.write_text("gains: {k1: 2.0}\ntau_max: constant:0.25\n")
    with private_context(DOMAIN_ID) as ctx:
        with pytest.raises(ParameterError, match=r"parameter k1=1\.5 disagrees with the problem .*gains\.k1 = 2\.0"):
            TriggerController(context=ctx, parameter_overrides=[Parameter("problem", value=str(path)),
                                                                Parameter("policy", value="tau_max"),
                                                                Parameter("k1", value=1.5)])
        with pytest.raises(ParameterError, match=r"parameter tau_max='mati' .*tau_max = lmi"):
            TriggerController(context=ctx, parameter_overrides=[Parameter("policy", value="tau_max"),
                                                                Parameter("tau_max", value="mati")])
        with pytest.raises(ParameterError, match=r"parameter e_w_half_width=\(0\.2, 0\.2\) .*\(0\.3, 0\.3\)"):
            ParticleFilterNode(context=ctx, parameter_overrides=[Parameter("e_w_half_width", value=[0.2, 0.2])])
        with pytest.raises(ParameterError, match="unknown problem preset 'nonsense'"):
            ParticleFilterNode(context=ctx, parameter_overrides=[Parameter("problem", value="nonsense")])
        controller = TriggerController(context=ctx, parameter_overrides=[
            Parameter("problem", value=str(path)), Parameter("policy", value="tau_max"),
            Parameter("k2", value=1.2)])  # given and equal: accepted
        try:
            assert controller._problem.gains.k1 == 2.0 and controller._problem.tau_max.value == 0.25
            decision = controller.policy.decide(np.array([0.1, 0.0, 0.0]), np.array([1.0, 1.0]))
            assert decision.tau == pytest.approx(0.25)
        finally:
            controller.destroy_node()
        node = ParticleFilterNode(context=ctx, parameter_overrides=[
            Parameter("problem", value="tradeoff"), Parameter("problem_set", value="noise.nu_half_width=[0.1,0.1,0.1]"),
            Parameter("n_particles", value=50)])
        try:
            assert tuple(node._filter._nu_half) == (0.1, 0.1, 0.1)
        finally:
            node.destroy_node()
