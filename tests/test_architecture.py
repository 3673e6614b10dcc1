"""The layering rule: ``selftrig_ros.core`` imports neither rclpy nor the nodes or the CLI.

Every module of the core package is imported in a fresh interpreter (so nothing another test
imported counts), then the interpreter's modules are checked.
"""

from __future__ import annotations

import json
import subprocess
import sys

PROBE = """
import importlib, json, pkgutil, sys
import selftrig_ros.core as core
names = [m.name for m in pkgutil.walk_packages(core.__path__, "selftrig_ros.core.")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(sys.modules)}))
"""

FORBIDDEN = ("rclpy", "selftrig_ros.nodes", "selftrig_ros.cli", "selftrig_ros.launcher")


def test_core_imports_no_ros_nodes_or_cli():
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=300, check=True)
    report = json.loads(result.stdout.splitlines()[-1])
    # The folders of the method are all there (a move that dropped one would pass vacuously).
    packages = {name.split(".")[2] for name in report["modules"] if name.count(".") >= 3}
    assert {"dynamics", "stability", "dp", "estimation", "evaluation"} <= packages, packages
    leaked = [name for name in report["loaded"] if name.startswith(FORBIDDEN)]
    assert leaked == [], f"core pulled in {leaked}"
