"""ament_python package: the colcon build installs the node executables to lib/selftrig_ros."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "selftrig_ros"

NODE_EXECUTABLES = {
    "plant_sim": "selftrig_ros.nodes.plant_sim:main",
    "reference_generator": "selftrig_ros.nodes.reference_generator:main",
    "particle_filter": "selftrig_ros.nodes.particle_filter:main",
    "trigger_controller": "selftrig_ros.nodes.trigger_controller:main",
    "recorder": "selftrig_ros.nodes.recorder:main",
    "robot_bridge": "selftrig_ros.nodes.robot_bridge:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.json")),
        # Problem presets (core.problem.load_problem; found by core.paths.default_problems_dir).
        (f"share/{PACKAGE}/config/problems", glob("config/problems/*.yaml")),
        # Training presets (selftrig train --training; core.paths.default_training_dir).
        (f"share/{PACKAGE}/config/training", glob("config/training/*.yaml")),
        # Fast DDS profiles of the node processes (nodes.dds_profile; core.paths.fast_dds_profiles_dir).
        (f"share/{PACKAGE}/config/fastdds", glob("config/fastdds/*.xml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        # models -> ../../models (the repository's models/, shipped with the install).
        (f"share/{PACKAGE}/models", [path for path in glob("models/*.pt") + glob("models/*.json") + glob("models/*.npz")
                                     if ".training." not in path]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="selftrig_ros maintainers",
    maintainer_email="maintainers@users.noreply.example",
    description="Optimal self-triggered feedback for a unicycle robot by approximate dynamic programming.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{name} = {target}" for name, target in NODE_EXECUTABLES.items()]
        + ["selftrig = selftrig_ros.cli:main"],
    },
)
