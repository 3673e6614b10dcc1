"""Fault injection: bad parameters (start-up and runtime) on every node, bad CLI input.

Parameters: every node refuses an out-of-range and a wrong-type value at start-up
(ParameterError naming the parameter; the executable exits 1 with one log line and no
traceback) and at runtime (set_parameters answers successful=False with the reason; the
configuration in force is unchanged).
CLI: every ``selftrig`` subcommand exits 2 on bad arguments or unreadable files, with exactly one
``error:`` line on stderr and no traceback.
"""

from __future__ import annotations

import subprocess

import pytest

pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from rosutil import REPO, executable, private_context, ros_env  # noqa: E402
from selftrig_ros.nodes.parameters import ParameterError  # noqa: E402

DOMAIN_ID = 76
SELFTRIG = REPO / ".venv" / "bin" / "selftrig"

# node -> (constructor path, out-of-range (name, value), wrong type (name, value), runtime-writable name)
NODES = {
    "plant_sim": ("selftrig_ros.nodes.plant_sim:PlantSim", ("tick_period", 5.0), ("duration", "long"),
                  "watchdog_timeout"),
    "reference_generator": ("selftrig_ros.nodes.reference_generator:ReferenceGenerator", ("rate", 0.0),
                            ("seed", 1.5), None),
    "particle_filter": ("selftrig_ros.nodes.particle_filter:ParticleFilterNode", ("n_particles", 1),
                        ("resampler", 3), "command_wait"),
    "trigger_controller": ("selftrig_ros.nodes.trigger_controller:TriggerController", ("tau_min", -1.0),
                           ("model_path", 2.0), "period"),
}
CONTROLLER_BASE = [Parameter("policy", value="tau_max"), Parameter("problem_set", value="tau_max=constant:0.3")]


def _factory(path: str):
    import importlib

    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def _base(node: str) -> list[Parameter]:
    sim_time = [] if node == "plant_sim" else [Parameter("use_sim_time", value=True)]
    return sim_time + (list(CONTROLLER_BASE) if node == "trigger_controller" else [])


@pytest.mark.parametrize("node", sorted(NODES))
def test_start_up_rejects_out_of_range_and_wrong_type_naming_the_parameter(node):
    factory, out_of_range, wrong_type, _ = NODES[node]
    with private_context(DOMAIN_ID) as ctx:
        for name, value in (out_of_range, wrong_type):
            overrides = [p for p in _base(node) if p.name != name] + [Parameter(name, value=value)]
            with pytest.raises(ParameterError, match=name):
                _factory(factory)(context=ctx, parameter_overrides=overrides)


@pytest.mark.parametrize("node", sorted(NODES))
def test_runtime_changes_are_rejected_with_reasons_and_change_nothing(node):
    factory, (range_name, range_value), (type_name, type_value), writable = NODES[node]
    with private_context(DOMAIN_ID) as ctx:
        instance = _factory(factory)(context=ctx, parameter_overrides=_base(node))
        try:
            before = instance.config
            cases = [(range_name, range_value, ("read-only", range_name)), (type_name, type_value, ("read-only", type_name))]
            if writable is not None:
                # rclpy answers a type mismatch itself (before the node's callback), without the name.
                cases += [(writable, -1.0, (writable,)), (writable, "soon", ("Wrong parameter type",))]
            for name, value, reasons in cases:
                result = instance.set_parameters([Parameter(name, value=value)])[0]
                assert not result.successful, (name, value)
                assert any(reason in result.reason for reason in reasons), result.reason
            assert instance.config == before
            assert instance.diagnostics.counters.get("parameter_changes_applied", 0) == 0
        finally:
            instance.destroy_node()


@pytest.mark.graph
@pytest.mark.parametrize("node", sorted(NODES))
def test_executables_exit_1_with_one_line_on_a_bad_parameter(node, tmp_path):
    _, (name, value), _, _ = NODES[node]
    log = tmp_path / "node.log"
    with open(log, "wb") as out:
        process = subprocess.run([str(executable(node)), "--ros-args", "-p", f"{name}:={value}"],
                                 env=ros_env(DOMAIN_ID), stdout=out, stderr=subprocess.STDOUT, timeout=120)
    text = log.read_text()
    assert process.returncode == 1, text
    assert "Traceback" not in text and name in text
    assert len([line for line in text.splitlines() if "ERROR" in line]) == 1, text


@pytest.mark.graph
@pytest.mark.parametrize("parameter", ["bag_path:=5", "topics:=3"])
def test_recorder_exits_1_with_one_line_on_a_wrong_type(parameter, tmp_path):
    process = subprocess.run([str(executable("recorder")), "--ros-args", "-p", parameter], env=ros_env(DOMAIN_ID),
                             capture_output=True, text=True, timeout=120)
    output = process.stdout + process.stderr
    assert process.returncode == 1 and "Traceback" not in output, output
    assert f"parameter '{parameter.split(':')[0]}'" in output


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    (root / "existing").mkdir()
    (root / "junk.mcap").write_bytes(b"junk")
    (root / "bad.json").write_text("{")
    (root / "bad.yaml").write_text("x: [1")
    (root / "empty.pt").write_bytes(b"")
    # A real bag cut in half (a recording whose disk filled up).
    from selftrig_ros.bagio import BagWriter

    with BagWriter(root / "bag") as writer:
        writer.add_topic("/robot/pose", "geometry_msgs/msg/PoseStamped")
    mcap = next((root / "bag").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    return root


CLI_CASES = {
    "echo_missing_topic": ["echo"],
    "echo_bad_timeout": ["echo", "robot/pose", "--timeout", "abc"],
    "topics_negative_duration": ["topics", "--duration", "-1"],
    "record_negative_duration": ["record", "{root}/new", "--duration", "-1"],
    "report_missing_bag": ["report", "{root}/nowhere"],
    "report_not_mcap": ["report", "{root}/junk.mcap"],
    "report_truncated_bag": ["report", "{root}/bag"],
    "report_bad_cost_json": ["report", "{root}/bag", "--cost-json", "{root}/bad.json"],
    "evaluate_bad_episodes": ["evaluate", "--episodes", "abc"],
    "evaluate_bad_drop": ["evaluate", "--drop", "1.5"],
    "evaluate_unreadable_model": ["evaluate", "--episodes", "1", "--policies", "adp", "--model", "{root}/empty.pt",
                                  "--tau-max", "mati"],
    "graph_negative_duration": ["graph", "--duration", "-1"],
    "graph_missing_params": ["graph", "--params", "{root}/nowhere.yaml"],
    "graph_bad_domain": ["graph", "--domain-id", "999"],
    "train_bad_tau_max": ["train", "--tau-max", "bogus", "--out", "{root}/train", "--quick"],
    "decide_bad_state": ["decide", "a", "b", "c", "--ref", "1", "1"],
    "decide_missing_model": ["decide", "1", "2", "3", "--ref", "1", "1", "--model", "{root}/nowhere.pt",
                             "--tau-max", "mati"],
    "decide_unreadable_model": ["decide", "1", "2", "3", "--ref", "1", "1", "--model", "{root}/junk.mcap",
                                "--tau-max", "mati"],
    "unknown_command": ["fly"],
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_fails_with_one_error_line_and_no_traceback(files, case):
    argv = [a.format(root=files) for a in CLI_CASES[case]]
    process = subprocess.run([str(SELFTRIG), *argv], env=ros_env(DOMAIN_ID), capture_output=True, text=True,
                             timeout=120, stdin=subprocess.DEVNULL)
    assert process.returncode == 2, (process.returncode, process.stderr)
    assert "Traceback" not in process.stderr
    errors = [line for line in process.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, process.stderr
    assert errors[0].startswith("selftrig"), errors[0]
