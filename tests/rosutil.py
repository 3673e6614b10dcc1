"""Shared helpers for ROS graph tests: subprocess environment, deadlines, private contexts.

Every test module picks its own ROS_DOMAIN_ID (see the brief's assigned ranges) and passes it to
:func:`ros_env` for subprocesses and to :func:`private_context` for in-process nodes, so that
concurrent test runs never see each other's graph.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros2_ws" / "install"
PACKAGE_LIB = INSTALL / "selftrig_ros" / "lib" / "selftrig_ros"
ROS_LOG_DIR = REPO / "build" / "ros_log"
VENV = Path(sys.prefix)


def executable(name: str) -> Path:
    """Installed node executable ``name`` (skips the test when the colcon install is missing)."""
    import pytest

    path = PACKAGE_LIB / name
    if not path.exists():
        pytest.skip(f"{path} is missing: run `make setup` first")
    return path


def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    """Environment for a ROS subprocess on ``domain_id``: localhost-only discovery, log dir in build/.

    AMENT_PREFIX_PATH lists the colcon install and the venv (where the wheel packages put their
    ament index), so installed executables find the message packages without setup.bash.
    """
    env = dict(os.environ)
    prefixes = [str(INSTALL / "selftrig_ros"), str(VENV)]
    existing = env.get("AMENT_PREFIX_PATH")
    if existing:
        prefixes.append(existing)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_LOG_DIR=str(ROS_LOG_DIR),
        AMENT_PREFIX_PATH=os.pathsep.join(prefixes),
        PYTHONUNBUFFERED="1",
    )
    env.update(extra)
    ROS_LOG_DIR.mkdir(parents=True, exist_ok=True)
    return env


def wait_for(predicate: Callable[[], bool], timeout: float, *, step: Callable[[], None] | None = None,
             what: str = "condition") -> None:
    """Poll ``predicate`` until it is true or ``timeout`` seconds pass (then AssertionError).

    ``step`` runs between polls (e.g. ``lambda: executor.spin_once(timeout_sec=0.05)``); without it
    the poll pauses 20 ms so that the wait does not spin a core.
    """
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")
        if step is not None:
            step()
        else:
            time.sleep(0.02)


@contextlib.contextmanager
def private_context(domain_id: int) -> Iterator[object]:
    """An initialised rclpy Context on ``domain_id`` (no signal handlers), shut down on exit."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    # In-process nodes read the discovery range from this process's environment.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        context.try_shutdown()


def run_beside(graph, observer, *, timeout: float, during: Callable[[], None] | None = None,
               wait_timeout: float = 5.0):
    """Start ``graph`` (selftrig_ros.launcher.Graph) and spin ``observer`` (an in-process node
    declared among its observers) until the plant ends its run or a node exits, at most
    ``timeout`` wall seconds; ``during()`` after every spin. Then drain what is still in flight,
    wait for the graph and stop it. Returns (graph result, {node: log tail})."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=observer.context)
    executor.add_node(observer)
    try:
        graph.start()
        plant = graph.processes["plant_sim"].process
        others = [p.process for n, p in graph.processes.items() if n != "plant_sim"]
        deadline = time.monotonic() + timeout
        while plant.poll() is None and all(p.poll() is None for p in others) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            if during is not None:
                during()
        for _ in range(20):  # the plant's final messages
            executor.spin_once(timeout_sec=0.01)
        result = graph.wait(timeout=wait_timeout)
    finally:
        graph.stop()
        executor.shutdown()
        observer.destroy_node()
    return result, {name: process.log_tail() for name, process in graph.processes.items()}
