"""Launch the selftrig_ros graph on a full ROS 2 install: `ros2 launch selftrig_ros selftrig.launch.py`.

Arguments (`ros2 launch selftrig_ros selftrig.launch.py --show-args`); each one left empty keeps
the value of the parameter file, which is the one source of the defaults:

    params_file       YAML with one /**/node section per node (default: the package's config/selftrig.yaml)
    namespace         namespace of every node, e.g. /lab (default: none). /clock and
                      /selftrig/readiness stay global: one run per ROS domain.
    robots            fleet size N: one plant_sim simulating robot1 ... robotN, and a reference
                      generator, filter and controller per robot in <namespace>/robotk (default 1:
                      one robot, no robot namespace). fleet.launch.py is this file with robots 4.
    policy            adp | tau_max | periodic | event
    duration          sim seconds until plant_sim ends the run
    real_time_factor  sim seconds per wall second
    record            bag directory: also run the recorder (the start waits for it)
    use_sim_time      true | false for every node but plant_sim (which owns sim time)
    transmit_at_reference_changes
                      true | false: the controller also transmits at each of its reference_changes

plant_sim ends the run at its `duration`; its exit shuts the launch down. Without ros2 launch,
`selftrig graph` starts the same executables with the same file and the same overrides
(selftrig_ros.launcher.run_overrides).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from selftrig_ros.launcher import GRAPH_NODES, NAMESPACES_OPTION, plan_graph, run_overrides

ARGUMENTS = {
    "namespace": "namespace of every node, e.g. /lab (empty: none)",
    "robots": "fleet size N: robot1 ... robotN on one plant_sim (empty: 1, one robot without a robot namespace)",
    "policy": "triggering policy: adp | tau_max | periodic | event (empty: the parameter file's)",
    "duration": "sim seconds until plant_sim ends the run (empty: the parameter file's)",
    "real_time_factor": "sim seconds per wall second (empty: the parameter file's)",
    "record": "bag directory (must not exist): also run the recorder (empty: no recording)",
    "use_sim_time": "true | false for every node but plant_sim (empty: the parameter file's, true)",
    "transmit_at_reference_changes": "true | false: the controller also transmits at each of its reference_changes "
                                     "(empty: the parameter file's, false)",
}


def _float(name: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"launch argument {name}:={text!r} is not a number") from None


def _count(name: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"launch argument {name}:={text!r} is not an integer") from None


def _boolean(name: str, text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise ValueError(f"launch argument {name}:={text!r} must be true or false")
    return text.lower() == "true"


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context).strip() for name in ARGUMENTS}
    params_file = LaunchConfiguration("params_file").perform(context)
    overrides = run_overrides(
        duration=_float("duration", value["duration"]) if value["duration"] else None,
        real_time_factor=_float("real_time_factor", value["real_time_factor"]) if value["real_time_factor"] else None,
        policy=value["policy"] or None,
        record=os.path.abspath(value["record"]) if value["record"] else None,
        use_sim_time=_boolean("use_sim_time", value["use_sim_time"]) if value["use_sim_time"] else None,
        transmit_at_reference_changes=(_boolean("transmit_at_reference_changes", value["transmit_at_reference_changes"])
                                       if value["transmit_at_reference_changes"] else None))
    names = GRAPH_NODES + (("recorder",) if value["record"] else ())
    robots = _count("robots", value["robots"]) if value["robots"] else 1
    base = value["namespace"].strip("/")
    nodes = {}
    for planned in plan_graph(names, overrides, robots=robots):
        namespace = "/".join(part for part in (base, planned.namespace) if part)
        # A fleet's robot nodes of one kind share a process, each node in its robot's namespace
        # (launcher.plan_graph); a namespace remap would move all of them, so none is given.
        hosted = [NAMESPACES_OPTION] + ["/" + "/".join(p for p in (base, robot) if p) for robot in planned.hosted]
        nodes[planned.key] = Node(package="selftrig_ros", executable=planned.executable, name=planned.executable,
                                  namespace=f"/{namespace}" if namespace and not planned.hosted else None,
                                  arguments=hosted if planned.hosted else None,
                                  parameters=[params_file] + ([planned.parameters] if planned.parameters else []),
                                  output="screen")
    return list(nodes.values()) + [
        RegisterEventHandler(OnProcessExit(target_action=nodes["plant_sim"], on_exit=[EmitEvent(event=Shutdown())]))]


def generate_launch_description(defaults: dict[str, str] | None = None):
    """The launch description; ``defaults`` replace the arguments' empty defaults (fleet.launch.py)."""
    defaults = defaults or {}
    default_params = os.path.join(get_package_share_directory("selftrig_ros"), "config", "selftrig.yaml")
    return LaunchDescription(
        [DeclareLaunchArgument("params_file", default_value=default_params,
                               description="YAML parameter file with one /**/node section per node")]
        + [DeclareLaunchArgument(name, default_value=defaults.get(name, ""), description=text)
           for name, text in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
