"""Pip-only launcher: the installed node executables as processes, stopped cleanly.

The same executables that ``ros2 run`` / ``ros2 launch`` would start (the colcon install's
``lib/selftrig_ros/<node>``) run with ``--ros-args --params-file <yaml> -p name:=value ...``.
:func:`plan_graph` says which processes a run has, in which namespace, with which overrides; the
launch files use the same plan. A fleet of N robots is one plant_sim (one /clock) simulating
robot1 ... robotN, and per robot a reference generator, filter and controller in ``/robotk``,
the nodes of one kind in one process; one robot (N = 1) is the fleet of one, in the graph's own
namespace.
The run ends when plant_sim exits (it reaches ``duration``); the other nodes then get SIGINT,
SIGTERM after ``stop_timeout``, SIGQUIT (stack dump to the node's log) after another and SIGKILL
1 s later. Any node that exits
non-zero or dies before the plant finished makes the run fail.

With ``realtime_priority`` N > 0 the nodes on the measurement -> cmd_vel path
(:data:`REALTIME_NODES`) run under ``chrt -f N`` (SCHED_FIFO, the usual real-time deployment of
a ROS 2 control path; the same as ``ros2 run --prefix 'chrt -f N'``): they then win a core as
soon as a message wakes them, instead of queueing behind the plant, the recorder or the
reference generator. It needs CAP_SYS_NICE or an rtprio limit (``ulimit -r``); the launcher
checks that before starting anything.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from selftrig_ros.core.errors import SelftrigError

GRAPH_NODES = ("reference_generator", "plant_sim", "particle_filter", "trigger_controller")
#: The nodes of which a fleet runs one per robot (in the robot's namespace).
ROBOT_NODES = ("reference_generator", "particle_filter", "trigger_controller")
#: Command-line option (before ``--ros-args``) of a robot node's process that hosts one node per
#: robot of a fleet: ``particle_filter --namespaces /robot1 /robot2 --ros-args ...``.
NAMESPACES_OPTION = "--namespaces"
#: The largest fleet `selftrig graph --robots` and fleet.launch.py accept.
MAX_ROBOTS = 64
#: The nodes that coordinate the start-up handshake: plant_sim (a simulated robot, which also
#: ends the run) or robot_bridge (any robot's odometry; the run ends when it is stopped).
COORDINATORS = ("plant_sim", "robot_bridge")
REALTIME_NODES = ("particle_filter", "trigger_controller")
PACKAGE = "selftrig_ros"


class LaunchError(SelftrigError):
    """The graph could not be started (missing install or parameter file)."""


def repo_root() -> Path:
    return Path(__file__).resolve().parents[3]


def default_install() -> Path:
    """The colcon install of this checkout (ros2_ws/install)."""
    return repo_root() / "ros2_ws" / "install"


def default_params_file(install: Path | None = None) -> Path:
    """config/selftrig.yaml in the install's share directory (the source copy when not installed)."""
    installed = (install or default_install()) / PACKAGE / "share" / PACKAGE / "config" / "selftrig.yaml"
    return installed if installed.exists() else Path(__file__).resolve().parents[1] / "config" / "selftrig.yaml"


def ros_environment(domain_id: int, install: Path, log_dir: Path, base: Mapping[str, str] | None = None) -> dict:
    """Environment of a node process: its domain, localhost discovery, ament index, log directory.

    AMENT_PREFIX_PATH lists the package install and the venv (``sys.prefix``), where the rclpy and
    message wheels put their ament index; no setup.bash is needed.
    """
    env = dict(os.environ if base is None else base)
    prefixes = [str(install / PACKAGE), sys.prefix]
    if env.get("AMENT_PREFIX_PATH"):
        prefixes.append(env["AMENT_PREFIX_PATH"])
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(log_dir / "ros"), AMENT_PREFIX_PATH=os.pathsep.join(prefixes),
               PYTHONUNBUFFERED="1")
    return env


def format_parameter(value: Any) -> str:
    """A ``-p name:=value`` value in the YAML form rcl parses (floats keep a decimal point)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        # Strings quoted inside arrays: [''] is an array of one empty string, [] has no type.
        return "[" + ", ".join("'" + v.replace("'", "''") + "'" if isinstance(v, str) else format_parameter(v)
                               for v in value) + "]"
    return str(value)


def run_overrides(*, duration: float | None = None, real_time_factor: float | None = None,
                  policy: str | None = None, fallback: str | None = None, record: str | None = None,
                  use_sim_time: bool | None = None, executor: str | None = None,
                  transmit_at_reference_changes: bool | None = None) -> dict[str, dict[str, Any]]:
    """Node parameter overrides for one run, shared by ``selftrig graph`` and the launch files.

    Every argument left None keeps the parameter file's value: config/selftrig.yaml is the one
    source of the defaults. ``record`` is the bag path of the recorder (:func:`plan_graph` makes
    it a participant of the start-up handshake); ``use_sim_time`` applies to every node but
    plant_sim, which owns sim time; ``executor`` (nodes.runtime.EXECUTORS) to every graph node.
    """
    overrides: dict[str, dict[str, Any]] = {"plant_sim": {}, "trigger_controller": {}}
    if duration is not None:
        overrides["plant_sim"]["duration"] = float(duration)
    if real_time_factor is not None:
        overrides["plant_sim"]["real_time_factor"] = float(real_time_factor)
    for key, value in (("policy", policy), ("fallback", fallback),
                       ("transmit_at_reference_changes", transmit_at_reference_changes)):
        if value is not None:
            overrides["trigger_controller"][key] = value
    nodes = [n for n in GRAPH_NODES if n != "plant_sim"]
    if record is not None:
        overrides["recorder"] = {"bag_path": str(record)}
        nodes.append("recorder")
    if use_sim_time is not None:
        for node in nodes:
            overrides.setdefault(node, {})["use_sim_time"] = bool(use_sim_time)
    if executor is not None:
        for node in GRAPH_NODES:
            overrides.setdefault(node, {})["executor"] = executor
    return overrides


def robot_names(robots: int) -> tuple[str, ...]:
    """The robots' namespaces, relative to the graph's: ``("",)`` for one, robot1 ... robotN for a fleet."""
    if not isinstance(robots, int) or isinstance(robots, bool) or not 1 <= robots <= MAX_ROBOTS:
        raise LaunchError(f"robots must be an integer in [1, {MAX_ROBOTS}], got {robots!r}")
    return ("",) if robots == 1 else tuple(f"robot{k}" for k in range(1, robots + 1))


def fleet_topics(robots: tuple[str, ...]) -> list[str]:
    """The recorder's topics for ``robots``: every contract topic of every robot, the global ones once."""
    from selftrig_ros.topics import TOPICS

    global_topics = [t for t in TOPICS if t.startswith("/")]
    return global_topics + [f"{robot}/{t}" if robot else t for robot in robots for t in TOPICS
                            if not t.startswith("/")]


@dataclass(frozen=True)
class PlannedNode:
    """One process of a run: ``key`` names it (``particle_filter``, ``plant_sim``).

    ``hosted`` are the robot namespaces (relative to the graph's) of a fleet process that runs one
    node per robot (``--namespaces``, nodes.runtime.run_node); empty for a process of one node in
    ``namespace``.
    """

    key: str
    executable: str
    namespace: str
    parameters: dict[str, Any]
    hosted: tuple[str, ...] = ()

    @property
    def node_keys(self) -> list[str]:
        """The readiness names of the process's nodes (``robot2/particle_filter``, ``plant_sim``)."""
        if self.hosted:
            return [f"{robot}/{self.executable}" for robot in self.hosted]
        return [f"{self.namespace}/{self.executable}" if self.namespace else self.executable]


def plan_graph(nodes: tuple[str, ...], overrides: Mapping[str, Mapping[str, Any]] | None = None, *,
               robots: int = 1, observers: tuple[str, ...] = ()) -> list[PlannedNode]:
    """The processes of a run of ``nodes`` for a fleet of ``robots`` (shared by Graph and the launch files).

    Every node of :data:`ROBOT_NODES` in ``nodes`` runs once per robot, in the robot's namespace
    (none for one robot); in a fleet the nodes of one kind share a process (``hosted``): 4
    processes for any fleet size instead of 3 per robot, each a DDS participant that discovers all
    the others. The others (plant_sim or robot_bridge, the recorder) run once, in the
    graph's namespace. ``overrides`` are per executable and apply to each of its processes. The
    coordinator gets ``robots`` (plant_sim) and ``participants``: every other process and the
    ``observers``, unless ``overrides`` set them; a fleet's recorder records every robot's topics.

    Raises
    ------
    LaunchError
        Without exactly one coordinator, with overrides for nodes that are not started, a
        robot_bridge fleet (a bridge serves one robot), or ``robots`` out of range.
    """
    overrides = {name: dict(values) for name, values in (overrides or {}).items()}
    unknown = sorted(set(overrides) - set(nodes))
    if unknown:
        raise LaunchError(f"overrides for nodes that are not started: {', '.join(unknown)}")
    coordinators = [n for n in COORDINATORS if n in nodes]
    if len(coordinators) != 1:
        raise LaunchError(f"the graph needs exactly one of {', '.join(COORDINATORS)} (it starts the run), "
                          f"got {coordinators or 'none'}")
    names = robot_names(robots)
    if coordinators[0] == "robot_bridge" and robots > 1:
        raise LaunchError("robot_bridge serves one robot: start one graph per robot (one ROS domain each)")
    planned = []
    for node in nodes:
        parameters = dict(overrides.get(node, {}))
        if node in ROBOT_NODES:
            planned.append(PlannedNode(node, node, "", parameters, hosted=names if robots > 1 else ()))
        else:
            if node == "recorder" and robots > 1:
                parameters.setdefault("topics", fleet_topics(names))
            planned.append(PlannedNode(node, node, "", parameters))
    coordinator = next(p for p in planned if p.executable == coordinators[0])
    if coordinator.executable == "plant_sim":
        coordinator.parameters.setdefault("robots", list(names))
    coordinator.parameters.setdefault("participants", [key for p in planned if p is not coordinator
                                                       for key in p.node_keys] + list(observers))
    return planned


@dataclass
class NodeProcess:
    name: str
    process: subprocess.Popen
    log_path: Path

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class GraphResult:
    """Exit codes by node; ``ok`` when the plant finished and every node exited 0."""

    returncodes: dict[str, int]
    plant_finished: bool
    wall_seconds: float
    log_dir: Path
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.plant_finished and not self.problems and all(c == 0 for c in self.returncodes.values())


class Graph:
    """Start, supervise and stop one run of the node graph.

    Parameters
    ----------
    domain_id : ROS_DOMAIN_ID of every process.
    log_dir : one ``<node>.log`` per process (stdout and stderr) plus ROS's own logs.
    params_file : YAML with one ``/**/<node>`` section per node.
    overrides : ``{node: {parameter: value}}`` applied with ``-p`` after the file.
    nodes : executables to start (plant_sim or robot_bridge must be one of them).
    robots : fleet size (:func:`plan_graph`): each of :data:`ROBOT_NODES` runs once per robot.
    observers : names of nodes outside the launch that the run must wait for (a test probe, a
        fault injector): the plant's ``participants`` are every started node and these
        (nodes.readiness), unless ``overrides`` set them.
    install : colcon install prefix.
    realtime_priority : 0 (normal scheduling) or the SCHED_FIFO priority 1..99 of REALTIME_NODES.
    """

    def __init__(self, *, domain_id: int, log_dir: Path, params_file: Path | None = None,
                 overrides: Mapping[str, Mapping[str, Any]] | None = None,
                 nodes: tuple[str, ...] = GRAPH_NODES, robots: int = 1, observers: tuple[str, ...] = (),
                 install: Path | None = None, stop_timeout: float = 10.0, realtime_priority: int = 0) -> None:
        self.install = Path(install or default_install())
        self.params_file = Path(params_file or default_params_file(self.install))
        if not self.params_file.is_file():
            raise LaunchError(f"parameter file {self.params_file} does not exist")
        self.plan = {p.key: p for p in plan_graph(tuple(nodes), overrides, robots=robots, observers=observers)}
        if not 0 <= realtime_priority <= 99:
            raise LaunchError(f"realtime_priority must be 0 (off) or a SCHED_FIFO priority 1..99, "
                              f"got {realtime_priority!r}")
        self.realtime_priority = int(realtime_priority)
        self.domain_id = domain_id
        self.log_dir = Path(log_dir)
        self.nodes = tuple(self.plan)
        self.stop_timeout = stop_timeout
        self.processes: dict[str, NodeProcess] = {}
        self._started = 0.0

    def executable(self, name: str) -> Path:
        path = self.install / PACKAGE / "lib" / PACKAGE / name
        if not path.exists():
            raise LaunchError(f"{path} is missing: run `make setup` to build the colcon install")
        return path

    def command(self, key: str) -> list[str]:
        """The command line of process ``key`` (a node, or ``robotk/<node>`` in a fleet)."""
        planned = self.plan[key]
        command = [str(self.executable(planned.executable))]
        if planned.hosted:
            command += [NAMESPACES_OPTION] + [f"/{robot}" for robot in planned.hosted]
        command += ["--ros-args", "--params-file", str(self.params_file)]
        if planned.namespace:
            command += ["-r", f"__ns:=/{planned.namespace}"]
        if self.realtime_priority and planned.executable in REALTIME_NODES:
            command = ["chrt", "--fifo", str(self.realtime_priority)] + command
        for name, value in planned.parameters.items():
            command += ["-p", f"{name}:={format_parameter(value)}"]
        return command

    def start(self, delays: Mapping[str, float] | None = None) -> None:
        """Start every node; with ``delays``, node ``n`` starts ``delays[n]`` wall seconds after
        the first (in the order of the delays; missing nodes at 0). The readiness handshake makes
        the run independent of the order (tests/test_graph_startup.py)."""
        if self.realtime_priority and set(REALTIME_NODES) & {p.executable for p in self.plan.values()}:
            check_realtime(self.realtime_priority)
        delays = dict(delays or {})
        unknown = sorted(set(delays) - set(self.nodes))
        if unknown or not all(0.0 <= d < 3600.0 for d in delays.values()):
            raise LaunchError(f"start delays must be in [0, 3600) s for started nodes, got {delays!r}")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = ros_environment(self.domain_id, self.install, self.log_dir)
        commands = {name: self.command(name) for name in self.nodes}  # all missing executables fail first
        self._started = time.monotonic()
        for name in sorted(commands, key=lambda n: delays.get(n, 0.0)):
            command = commands[name]
            time.sleep(max(self._started + delays.get(name, 0.0) - time.monotonic(), 0.0))
            log_path = self.log_dir / f"{name.replace('/', '.')}.log"
            with open(log_path, "wb") as log:
                process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                           stdin=subprocess.DEVNULL, start_new_session=True,
                                           preexec_fn=_die_with_parent)
            self.processes[name] = NodeProcess(name, process, log_path)

    def wait(self, timeout: float) -> GraphResult:
        """Wait until the plant exits (or a node dies, or ``timeout`` wall seconds), then stop all."""
        if "plant_sim" not in self.processes:
            raise LaunchError("wait() needs plant_sim, which ends the run; stop a robot_bridge graph with stop()")
        problems: list[str] = []
        deadline = time.monotonic() + timeout
        plant = self.processes["plant_sim"].process
        while plant.poll() is None:
            died = [p for p in self.processes.values() if p.name != "plant_sim" and p.process.poll() is not None]
            if died:
                problems += [f"{p.name} exited with {p.process.returncode} before the run ended" for p in died]
                break
            if time.monotonic() > deadline:
                problems.append(f"the run did not end within {timeout:g} s")
                break
            time.sleep(0.05)  # polling child processes; no event to wait on across processes
        plant_finished = plant.poll() == 0 and not problems
        self.stop()
        codes = {name: p.process.returncode for name, p in self.processes.items()}
        problems += [f"{name} exited with {code}" for name, code in codes.items()
                     if code != 0 and not any(s.startswith(name) for s in problems)]
        return GraphResult(codes, plant_finished, time.monotonic() - self._started, self.log_dir, problems)

    def stop(self) -> None:
        """SIGINT every running node, then SIGTERM, each for ``stop_timeout``; then SIGQUIT and SIGKILL.

        A node still running after SIGTERM hangs outside its spin loop; SIGQUIT makes it write the
        stack of every thread to its log (nodes.runtime.install_stop_signals) before SIGKILL.
        """
        for sig, timeout in ((signal.SIGINT, self.stop_timeout), (signal.SIGTERM, self.stop_timeout),
                             (signal.SIGQUIT, 1.0), (signal.SIGKILL, self.stop_timeout)):
            running = [p.process for p in self.processes.values() if p.process.poll() is None]
            if not running:
                return
            for process in running:
                process.send_signal(sig)
            deadline = time.monotonic() + timeout
            for process in running:
                try:
                    process.wait(timeout=max(deadline - time.monotonic(), 0.0))
                except subprocess.TimeoutExpired:
                    pass


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the launcher dies (Linux PR_SET_PDEATHSIG).

    Without it a launcher killed by SIGKILL (or SIGTERM, which skips its ``finally``) leaves its
    nodes running, in their own sessions, in the same ROS domain as the next run: a benchmark
    run that was interrupted once spoiled the next run's streams that way.
    """
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def check_realtime(priority: int) -> None:
    """Raise LaunchError unless this process may start children under SCHED_FIFO ``priority``."""
    probe = ["chrt", "--fifo", str(priority), "true"]
    try:
        completed = subprocess.run(probe, capture_output=True, text=True, timeout=10)
    except FileNotFoundError as exc:
        raise LaunchError("realtime_priority needs chrt (util-linux), which is not installed") from exc
    if completed.returncode != 0:
        raise LaunchError(f"realtime_priority {priority}: `{' '.join(probe)}` failed ({completed.stderr.strip()}); "
                          "SCHED_FIFO needs CAP_SYS_NICE or an rtprio limit (ulimit -r)")


def run_graph(*, domain_id: int, log_dir: Path, timeout: float, delays: Mapping[str, float] | None = None,
              **graph_kwargs) -> GraphResult:
    """Start the graph (``delays`` as in :meth:`Graph.start`), wait for the run to end and stop it
    (also on exceptions)."""
    graph = Graph(domain_id=domain_id, log_dir=log_dir, **graph_kwargs)
    try:
        graph.start(delays)
        return graph.wait(timeout)
    finally:
        graph.stop()
