"""A fleet: `ros2 launch selftrig_ros fleet.launch.py robots:=4`.

selftrig.launch.py with ``robots`` defaulting to 4 (every argument of that file applies, see its
docstring or ``--show-args``): one plant_sim simulates robot1 ... robotN on one /clock, each robot
has its own reference generator, particle filter and trigger controller in /robotk, and in
lockstep sim time waits at every instant until every robot transmitting then has its answer.
"""

import importlib.util
import os

FLEET_DEFAULTS = {"robots": "4"}


def generate_launch_description():
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "selftrig.launch.py")
    spec = importlib.util.spec_from_file_location("selftrig_launch", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description(FLEET_DEFAULTS)
