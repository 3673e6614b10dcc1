"""The launch file's own logic, without ros2 launch (not installable here): each argument becomes the
same typed override as in `selftrig graph`, an empty one keeps the parameter file's value.

`launch`, `launch_ros` and `ament_index_python` are replaced by recording stand-ins; what is
checked is what the file hands to launch_ros' Node.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

from selftrig_ros.launcher import GRAPH_NODES

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "src" / "selftrig_ros" / "launch" / "selftrig.launch.py"
FLEET_LAUNCH_FILE = LAUNCH_FILE.with_name("fleet.launch.py")


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


def _stand_ins() -> dict[str, types.ModuleType]:
    modules = {name: types.ModuleType(name) for name in (
        "launch", "launch.actions", "launch.event_handlers", "launch.events", "launch.substitutions",
        "launch_ros", "launch_ros.actions", "ament_index_python", "ament_index_python.packages")}
    modules["launch"].LaunchDescription = _Recorded
    for name in ("DeclareLaunchArgument", "EmitEvent", "OpaqueFunction", "RegisterEventHandler"):
        setattr(modules["launch.actions"], name, type(name, (_Recorded,), {}))
    modules["launch.event_handlers"].OnProcessExit = type("OnProcessExit", (_Recorded,), {})
    modules["launch.events"].Shutdown = type("Shutdown", (_Recorded,), {})
    modules["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    modules["launch_ros.actions"].Node = type("Node", (_Recorded,), {})
    modules["ament_index_python.packages"].get_package_share_directory = lambda package: f"/share/{package}"
    return modules


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem.replace(".", "_"), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def launch_file(monkeypatch):
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    return _load(LAUNCH_FILE)


@pytest.fixture
def fleet_launch_file(monkeypatch):
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    return _load(FLEET_LAUNCH_FILE)


def _nodes(launch_file, **arguments):
    description = launch_file.generate_launch_description()
    declared = {a.args[0]: a.kwargs["default_value"] for a in description.args[0] if a.args}
    context = {**declared, **arguments}
    opaque = next(a for a in description.args[0] if type(a).__name__ == "OpaqueFunction")
    actions = opaque.kwargs["function"](context)
    nodes = [a.kwargs for a in actions if type(a).__name__ == "Node"]
    keyed = {f"{(n['namespace'] or '').rstrip('/')}/{n['name']}".lstrip("/"): n for n in nodes}
    assert len(keyed) == len(nodes), "two nodes with one fully qualified name"
    return declared, keyed


def test_every_argument_is_declared_and_empty_keeps_the_parameter_file(launch_file):
    declared, nodes = _nodes(launch_file)
    assert set(declared) == {"params_file", "namespace", "robots", "policy", "duration", "real_time_factor",
                             "record", "use_sim_time", "transmit_at_reference_changes"}
    assert declared["params_file"] == "/share/selftrig_ros/config/selftrig.yaml"
    assert set(nodes) == set(GRAPH_NODES)
    for name, node in nodes.items():
        assert node["namespace"] is None
        if name != "plant_sim":
            assert node["parameters"] == [declared["params_file"]]
    # The coordinator is told what this launch starts: one robot in its namespace, the three nodes.
    assert nodes["plant_sim"]["parameters"][1] == {
        "robots": [""], "participants": ["reference_generator", "particle_filter", "trigger_controller"]}


def test_arguments_become_typed_overrides_as_in_selftrig_graph(launch_file, tmp_path):
    from selftrig_ros.launcher import run_overrides

    _, nodes = _nodes(launch_file, namespace="/robot1", policy="periodic", duration="30", real_time_factor="2",
                      record=str(tmp_path / "bag"), use_sim_time="true", transmit_at_reference_changes="true")
    assert set(nodes) == {f"robot1/{n}" for n in GRAPH_NODES + ("recorder",)}
    expected = run_overrides(duration=30.0, real_time_factor=2.0, policy="periodic", record=str(tmp_path / "bag"),
                             use_sim_time=True, transmit_at_reference_changes=True)
    for name, node in nodes.items():
        assert node["namespace"] == "/robot1"
        if name != "robot1/plant_sim":
            assert node["parameters"][1:] == ([expected[name.split("/")[-1]]] if expected.get(name.split("/")[-1])
                                              else []), name
    nodes = {name.split("/")[-1]: node for name, node in nodes.items()}
    plant = nodes["plant_sim"]["parameters"][1]
    assert plant["duration"] == 30.0 and isinstance(plant["duration"], float)  # 30 (int) would be refused
    assert "recorder" in plant["participants"] and "use_sim_time" not in plant
    assert nodes["recorder"]["parameters"][1]["bag_path"] == str(tmp_path / "bag")


def test_a_fleet_is_one_plant_and_one_process_per_kind_hosting_every_robot(launch_file, fleet_launch_file, tmp_path):
    _, nodes = _nodes(launch_file, robots="3", namespace="/lab", record=str(tmp_path / "bag"))
    robot_nodes = ("reference_generator", "particle_filter", "trigger_controller")
    assert set(nodes) == {"lab/plant_sim", "lab/recorder"} | set(robot_nodes)
    for name in robot_nodes:  # no namespace remap: it would move every hosted node
        assert nodes[name]["namespace"] is None
        assert nodes[name]["arguments"] == ["--namespaces", "/lab/robot1", "/lab/robot2", "/lab/robot3"]
    plant = nodes["lab/plant_sim"]["parameters"][1]
    assert plant["robots"] == ["robot1", "robot2", "robot3"]
    assert sorted(plant["participants"]) == sorted([f"robot{k}/{n}" for k in (1, 2, 3) for n in robot_nodes]
                                                   + ["recorder"])
    topics = nodes["lab/recorder"]["parameters"][1]["topics"]
    assert "robot3/selftrig/measurement" in topics and "/clock" in topics and "selftrig/measurement" not in topics
    declared, fleet = _nodes(fleet_launch_file)
    assert declared["robots"] == "4" and len(fleet) == 1 + 3
    assert fleet["particle_filter"]["arguments"] == ["--namespaces"] + [f"/robot{k}" for k in range(1, 5)]


@pytest.mark.parametrize("argument, value, reason", [("duration", "long", "not a number"), ("robots", "two", "integer"),
                                                     ("use_sim_time", "yes", "true or false")])
def test_a_bad_argument_is_refused_naming_it(launch_file, argument, value, reason):
    with pytest.raises(ValueError, match=f"{argument}:='{value}'.*{reason}"):
        _nodes(launch_file, **{argument: value})


def test_the_foxglove_layout_shows_only_contract_topics():
    """The shipped layout parses, and every topic a panel reads is in the topic contract (or the
    layout's own script output); the script reads selftrig/true_error."""
    import json
    import re

    from selftrig_ros.topics import TOPICS, topic_spec

    layout = json.loads((LAUNCH_FILE.parents[1] / "config" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    read = set(panels["3D!selftrig"]["topics"])
    for panel in panels.values():
        read |= {re.match(r"(/[a-z_/]+?)\.", path["value"]).group(1) for path in panel.get("paths", [])}
    scripts = {re.search(r'output = "([^"]+)"', n["sourceCode"]).group(1): n for n in layout["userNodes"].values()}
    for topic in sorted(read - set(scripts)):
        topic_spec(topic)  # KeyError for a topic that is not in the contract
    for source in scripts.values():
        assert all(topic in {"/" + t.lstrip("/") for t in TOPICS}
                   for topic in re.findall(r'inputs = \["([^"]+)"\]', source["sourceCode"]))
    ids = set(json.dumps(layout["layout"]).split('"'))
    assert set(panels) <= ids, "every configured panel is placed in the layout"


@pytest.mark.parametrize("argv", [["node", "--namespaces"], ["node", "--namespaces", "robot1"],
                                  ["node", "--namespaces", "/robot1", "/robot1"], ["node", "--namespaces", "//x"]])
def test_a_hosting_process_refuses_bad_namespaces_by_name(argv):
    pytest.importorskip("rclpy")
    from selftrig_ros.nodes.parameters import ParameterError
    from selftrig_ros.nodes.runtime import hosted_namespaces

    with pytest.raises(ParameterError, match="--namespaces needs distinct absolute namespaces"):
        hosted_namespaces(argv + ["--ros-args", "-p", "seed:=1"])


def test_a_hosting_process_reads_its_namespaces_before_the_ros_arguments():
    pytest.importorskip("rclpy")
    from selftrig_ros.nodes.runtime import hosted_namespaces

    assert hosted_namespaces(["node", "--ros-args", "-p", "seed:=1"]) is None
    assert hosted_namespaces(["node", "--namespaces", "/a/robot1", "/robot2", "--ros-args", "-r",
                              "__node:=particle_filter"]) == ("/a/robot1", "/robot2")
