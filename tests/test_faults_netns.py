"""Across hosts: the graph split over two network namespaces joined by a veth pair.

Namespace A ("robot") runs reference_generator, plant_sim and the recorder; namespace B
("base station") runs particle_filter and trigger_controller. The namespaces share nothing but
the veth link, whose two link-local addresses (169.254.77.1/30, .2/30) the test creates inside
them; no address or route of the host is touched, and deleting the namespaces removes the link.
Discovery: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (LOCALHOST would keep each participant on its
namespace's loopback; the negative control shows the graph then never comes up), multicast
routed onto the veth in both namespaces. See docs/multi_machine.md for real machines.

Needs root and ``ip netns`` (iproute2); skipped with the reason otherwise. faults_long.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import uuid
from pathlib import Path

import pytest

import faultutil
from rosutil import executable, ros_env

pytestmark = [pytest.mark.faults_long, pytest.mark.graph]

DOMAIN_ID = 80
ROBOT_NODES = ("recorder", "reference_generator", "plant_sim")
BASE_NODES = ("particle_filter", "trigger_controller")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture
def namespaces():
    """(robot namespace, base namespace) joined by a veth pair; deleted afterwards."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 (`ip`); see docs/multi_machine.md")
    tag = uuid.uuid4().hex[:6]
    robot, base = f"st_robot_{tag}", f"st_base_{tag}"
    try:
        _ip("netns", "add", robot)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"`ip netns add` is not permitted here: {exc.stderr.strip()}")
    try:
        _ip("netns", "add", base)
        _ip("link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        for ns, dev, address in ((robot, f"va{tag}", "169.254.77.1/30"), (base, f"vb{tag}", "169.254.77.2/30")):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", address, "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
            # SPDP discovery is multicast (239.255.0.1): route it onto the link.
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        yield robot, base
    finally:
        for ns in (robot, base):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


def _start(ns: str, command: list[str], log: Path, env: dict) -> subprocess.Popen:
    with open(log, "wb") as out:
        return subprocess.Popen(["ip", "netns", "exec", ns, *command], stdout=out, stderr=subprocess.STDOUT, env=env,
                                stdin=subprocess.DEVNULL, start_new_session=True)


def _run_split(robot: str, base: str, workdir: Path, discovery: str, plant: dict) -> tuple[dict, Path]:
    from selftrig_ros.launcher import Graph

    bag = workdir / "bag"
    graph = Graph(domain_id=DOMAIN_ID, log_dir=workdir, nodes=ROBOT_NODES + BASE_NODES, overrides={
        "plant_sim": {"duration": 12.0, "real_time_factor": 10.0, **plant},
        "trigger_controller": dict(faultutil.CONTROLLER), "recorder": {"bag_path": str(bag), "use_sim_time": True}})
    env = ros_env(DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE=discovery)
    processes = {name: _start(robot if name in ROBOT_NODES else base, graph.command(name), workdir / f"{name}.log", env)
                 for name in ROBOT_NODES + BASE_NODES}
    codes = {}
    try:
        processes["plant_sim"].wait(timeout=180)
    finally:
        for name, process in processes.items():
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
        for name, process in processes.items():
            try:
                codes[name] = process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                codes[name] = process.wait()
    return codes, bag


def test_graph_works_across_two_network_namespaces(namespaces, tmp_path):
    from selftrig_ros.bagio import read_bag

    for name in ROBOT_NODES + BASE_NODES:
        executable(name)
    robot, base = namespaces
    codes, bag = _run_split(robot, base, tmp_path, "SUBNET", {})
    logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}" for p in tmp_path.glob("*.log"))
    assert all(code == 0 for code in codes.values()), f"{codes}\n{logs}"
    stamps: dict[str, list[int]] = {}
    for item in read_bag(bag, topics=["/selftrig/measurement", "/selftrig/transmission_lost", "/cmd_vel"]):
        header = item.message if item.topic.endswith("lost") else item.message.header
        stamps.setdefault(item.topic, []).append(header.stamp.sec * 10**9 + header.stamp.nanosec)
    transmissions = sorted(stamps["/selftrig/measurement"] + stamps.get("/selftrig/transmission_lost", []))
    # Every transmission sensed in namespace A was answered from namespace B, with its stamp.
    assert len(transmissions) > 20 and sorted(stamps["/cmd_vel"]) == transmissions
    metrics = faultutil.bag_metrics(bag)
    assert metrics["finite"] and metrics["max_error_m"] < 0.75, metrics
    faultutil.write_results(faultutil.CAMPAIGN_DIR, "network_namespaces", {
        "discovery_range": "SUBNET", "robot_namespace_nodes": list(ROBOT_NODES), "base_namespace_nodes": list(BASE_NODES),
        "transmissions": len(transmissions), "commands": len(stamps["/cmd_vel"]), **metrics})


def test_localhost_discovery_does_not_cross_namespaces(namespaces, tmp_path):
    """Negative control: the split graph needs the link, so LOCALHOST discovery never starts it."""
    for name in ROBOT_NODES + BASE_NODES:
        executable(name)
    robot, base = namespaces
    codes, _ = _run_split(robot, base, tmp_path, "LOCALHOST", {"startup_timeout": 8.0})
    assert codes["plant_sim"] == 1
    assert "start-up timed out" in (tmp_path / "plant_sim.log").read_text()
