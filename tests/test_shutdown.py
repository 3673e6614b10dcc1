"""Shutdown that always ends: every node exits 0 soon after SIGINT or SIGTERM, in every state.

Each node runs as a real process (the installed executable, the command line of
selftrig_ros.launcher.Graph) and is stopped in four states:

* ``startup``: alone on its own ROS_DOMAIN_ID, spinning in its start-up wait (the graph is never
  complete: the plant waits for the controller's schedule, the controller for the filter, ...);
* ``running``: part of the whole graph (plant, reference, filter, controller, recorder) mid-run;
* ``lockstep``: the same graph with the controller frozen (SIGSTOP), so the plant sits in a
  lockstep wait for an answer and the filter for a command; the controller is resumed
  (SIGCONT) and stopped last;
* ``ended``: after the plant reached its duration and exited on its own (the launcher's case).

Signals: ``SIGINT``, ``SIGTERM``, and ``group``: what Ctrl-C on ``ros2 launch`` does, SIGINT to
the whole process group of the nodes (the terminal) followed at once by a second SIGINT to each
node (launch's own shutdown), i.e. two SIGINTs a few microseconds apart.

Checks: exit code 0 before a deadline (polled, not sleep-then-check) and nothing in the node's
output that looks like a traceback. A node still running at the deadline gets SIGQUIT (the
nodes dump every thread's stack, nodes.runtime.install_stop_signals) and SIGKILL; the dump is in
the failure message.

``make test`` runs every node in ``startup`` with each signal and one graph per other state.
``SELFTRIG_SOAK_CYCLES=50 pytest tests/test_shutdown.py -k soak -s`` (``make soak``) runs that
many start/stop cycles over every (state, signal) pair and writes the counts to
``build/shutdown_soak.json``.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

from rosutil import REPO, executable, private_context  # noqa: E402
from selftrig_ros.launcher import GRAPH_NODES, Graph, ros_environment  # noqa: E402

pytestmark = pytest.mark.graph

NODES = GRAPH_NODES + ("recorder",)
#: One domain per node for the start-up state (so that no graph forms), a few for the graphs.
STARTUP_DOMAINS = dict(zip(NODES, range(90, 95)))
GRAPH_DOMAINS = itertools.cycle(range(95, 100))
STATES = ("startup", "running", "lockstep", "ended")
SIGNALS = ("SIGINT", "SIGTERM", "group")

#: The requirement: exit within 1 s of the signal.
STOP_WITHIN_S = 1.0
#: Scheduling allowance on top of it. The nodes stop within SPIN_PERIOD (0.1 s) plus their
#: teardown (executor, node, context: ~0.15 s measured), so a clean stop takes ~0.3 s; the rest
#: covers a 2-core machine shared with the other nodes of the graph, other test processes and,
#: in the soak run, a CPU hog: up to five processes wake at once on the same signal and the
#: poll below sees an exit up to 5 ms late. 0.5 s is ~ten CFS scheduling periods; a node that
#: hangs (the failure this test is about) misses any deadline by seconds.
ALLOWANCE_S = 0.5
DEADLINE_S = STOP_WITHIN_S + ALLOWANCE_S
BAD_OUTPUT = ("Traceback", "Exception ignored", "Fatal Python error")
LEFT_WITHOUT_TEARDOWN = "leaving without the DDS teardown"


@dataclass
class Outcome:
    node: str
    state: str
    signal: str
    returncode: int | None
    seconds: float | None  # signal -> exit; None when it had to be killed
    bad_lines: list[str] = field(default_factory=list)
    output_tail: str = ""

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and self.seconds is not None and self.seconds <= DEADLINE_S \
            and not self.bad_lines

    def describe(self) -> str:
        took = "killed" if self.seconds is None else f"{self.seconds:.3f} s"
        return (f"{self.node} [{self.state}, {self.signal}]: exit {self.returncode} after {took}; "
                f"bad output {self.bad_lines}\n{self.output_tail}")


class DiagnosticsProbe:
    """In-test node on ``domain_id`` that keeps the latest /diagnostics values of each node."""

    def __init__(self, domain_id: int) -> None:
        self._context_manager = private_context(domain_id)
        self.context = self._context_manager.__enter__()
        self.node = Node(f"shutdown_probe_{domain_id}", context=self.context)
        self.latest: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            name = status.name.lstrip("/").split(":")[0]
            self.latest[name] = {kv.key: kv.value for kv in status.values}

    def spin(self, seconds: float = 0.02) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._context_manager.__exit__(None, None, None)


class NodeSet:
    """Node processes of one scenario, all in one process group (as under a terminal)."""

    def __init__(self, workdir: Path, domain_id: int, names: tuple[str, ...], *, duration: float = 600.0,
                 rate: float = 1.0, lockstep_timeout: float = 2.0) -> None:
        for name in names:
            executable(name)
        workdir.mkdir(parents=True, exist_ok=True)
        self.workdir = workdir
        overrides = {
            "plant_sim": {"duration": duration, "real_time_factor": rate, "lockstep_timeout": lockstep_timeout},
            # adp with the tau_max fallback: torch is loaded as in a normal run, and a model that
            # does not load (it is regenerated from time to time) does not stop the test.
            "trigger_controller": {"policy": "adp", "fallback": "tau_max"},
            "recorder": {"bag_path": str(workdir / "bag"), "use_sim_time": True},
        }
        graph = Graph(domain_id=domain_id, log_dir=workdir, nodes=NODES, overrides=overrides)
        env = ros_environment(domain_id, graph.install, workdir)
        self.processes: dict[str, subprocess.Popen] = {}
        self.outputs: dict[str, Path] = {}
        group = 0
        for name in names:
            self.outputs[name] = workdir / f"{name}.log"
            with open(self.outputs[name], "wb") as out:
                process = subprocess.Popen(graph.command(name), stdout=out, stderr=subprocess.STDOUT, env=env,
                                           stdin=subprocess.DEVNULL, process_group=group)
            group = group or process.pid
            self.processes[name] = process
        self.pgid = group

    def output(self, name: str) -> str:
        return self.outputs[name].read_text(errors="replace")

    def send(self, names, kind: str) -> float:
        """Send signal ``kind`` to ``names``; returns the monotonic time it was sent."""
        sent = time.monotonic()
        if kind == "group":
            os.killpg(self.pgid, signal.SIGINT)
            for name in names:
                self.processes[name].send_signal(signal.SIGINT)
        else:
            for name in names:
                self.processes[name].send_signal(getattr(signal, kind))
        return sent

    def await_exit(self, names, sent: float, state: str, kind: str) -> list[Outcome]:
        """Poll until every process in ``names`` exited or the deadline passed (then SIGQUIT, SIGKILL)."""
        deadline = sent + DEADLINE_S
        exited: dict[str, float] = {}
        while len(exited) < len(names) and time.monotonic() < deadline:
            for name in names:
                if name not in exited and self.processes[name].poll() is not None:
                    exited[name] = time.monotonic() - sent
            time.sleep(0.005)  # polling child processes: no event to wait on across processes
        for name in names:
            if name not in exited and self.processes[name].poll() is not None:
                exited[name] = time.monotonic() - sent
        hung = [name for name in names if name not in exited]
        self.kill(hung)
        return [self._outcome(name, state, kind, exited.get(name)) for name in names]

    def _outcome(self, name: str, state: str, kind: str, seconds: float | None) -> Outcome:
        text = self.output(name)
        bad = [line for line in text.splitlines() if any(pattern in line for pattern in BAD_OUTPUT)]
        return Outcome(name, state, kind, self.processes[name].returncode, seconds, bad,
                       "\n".join(text.splitlines()[-40:]) if (bad or seconds is None) else "")

    def kill(self, names) -> None:
        """SIGQUIT (stack dump into the node's output), then SIGKILL."""
        for name in names:
            if self.processes[name].poll() is None:
                self.processes[name].send_signal(signal.SIGCONT)
                self.processes[name].send_signal(signal.SIGQUIT)
        for name in names:
            try:
                self.processes[name].wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                self.processes[name].kill()
                self.processes[name].wait(timeout=10.0)

    def close(self) -> None:
        self.kill([name for name, p in self.processes.items() if p.poll() is None])


def _wait(predicate, probe: DiagnosticsProbe, timeout: float, what: str, nodes: NodeSet) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        died = {n: p.returncode for n, p in nodes.processes.items() if p.poll() is not None}
        if died or time.monotonic() > deadline:
            logs = "\n".join(f"--- {n}\n{nodes.output(n)[-2000:]}" for n in nodes.processes)
            raise AssertionError(f"waiting for {what}: {'exited ' + str(died) if died else 'timed out'}\n{logs}")
        probe.spin(0.02)


def _transmissions(probe: DiagnosticsProbe) -> int:
    return int(probe.latest.get("plant_sim", {}).get("transmissions", "0"))


def spinning(name: str, probe: DiagnosticsProbe, nodes: NodeSet) -> bool:
    """The node's /diagnostics timer ran, so it is in its spin loop. The recorder's timer runs on
    sim time, which does not advance without the plant: its last start-up log line instead (the
    loop starts right after it)."""
    if name == "recorder":
        return "recording" in nodes.output(name)
    return name in probe.latest


def stop_startup(workdir: Path, kind: str) -> list[Outcome]:
    """Every node alone on its own domain, stopped in its start-up wait."""
    probes = {name: DiagnosticsProbe(domain) for name, domain in STARTUP_DOMAINS.items()}
    sets = {}
    try:
        for name in NODES:
            sets[name] = NodeSet(workdir / f"startup_{name}", STARTUP_DOMAINS[name], (name,))
        waiting = set(NODES)
        deadline = time.monotonic() + 90.0
        outcomes = []
        while waiting:
            assert time.monotonic() < deadline, f"nodes never spun: {sorted(waiting)}"
            for name in sorted(waiting):
                probes[name].spin(0.01)
                if sets[name].processes[name].poll() is not None:
                    raise AssertionError(f"{name} exited early:\n{sets[name].output(name)[-3000:]}")
                if spinning(name, probes[name], sets[name]):
                    waiting.discard(name)
                    sent = sets[name].send([name], kind)
                    outcomes += sets[name].await_exit([name], sent, "startup", kind)
        return outcomes
    finally:
        for nodes in sets.values():
            nodes.close()
        for probe in probes.values():
            probe.close()


def stop_graph(workdir: Path, state: str, kind: str) -> list[Outcome]:
    """The whole graph, stopped mid-run, in a lockstep wait, or after the plant's run ended."""
    domain_id = next(GRAPH_DOMAINS)
    probe = DiagnosticsProbe(domain_id)
    if state == "ended":
        nodes = NodeSet(workdir, domain_id, NODES, duration=3.0, rate=10.0)
    else:
        nodes = NodeSet(workdir, domain_id, NODES, lockstep_timeout=120.0 if state == "lockstep" else 2.0)
    try:
        outcomes = []
        if state == "ended":
            plant = nodes.processes["plant_sim"]
            deadline = time.monotonic() + 90.0
            while plant.poll() is None and time.monotonic() < deadline:
                probe.spin(0.05)
            outcomes.append(nodes._outcome("plant_sim", state, "none (ran to its duration)",
                                           None if plant.poll() is None else 0.0))
            others = tuple(n for n in NODES if n != "plant_sim")
            outcomes += nodes.await_exit(others, nodes.send(others, kind), state, kind)
            return outcomes
        _wait(lambda: _transmissions(probe) >= 3, probe, 90.0, "the run to start", nodes)
        if state == "running":
            outcomes += nodes.await_exit(NODES, nodes.send(NODES, kind), state, kind)
            return outcomes
        controller = nodes.processes["trigger_controller"]
        controller.send_signal(signal.SIGSTOP)
        probe.latest.pop("plant_sim", None)
        _wait(lambda: probe.latest.get("plant_sim", {}).get("status/phase", "") == "holding", probe, 30.0,
              "the plant's lockstep wait", nodes)
        others = tuple(n for n in NODES if n != "trigger_controller")
        outcomes += nodes.await_exit(others, nodes.send(others, kind), state, kind)
        controller.send_signal(signal.SIGCONT)
        outcomes += nodes.await_exit(("trigger_controller",), nodes.send(("trigger_controller",), kind), state, kind)
        return outcomes
    finally:
        nodes.close()
        probe.close()


def _assert_all_ok(outcomes: list[Outcome]) -> None:
    failed = [o for o in outcomes if not o.ok]
    assert not failed, "\n\n".join(o.describe() for o in failed)


@pytest.mark.parametrize("kind", SIGNALS)
def test_every_node_stops_in_its_startup_wait(tmp_path, kind):
    _assert_all_ok(stop_startup(tmp_path, kind))


@pytest.mark.parametrize("state, kind", [("running", "group"), ("lockstep", "SIGTERM"), ("ended", "SIGINT")])
def test_graph_stops(tmp_path, state, kind):
    outcomes = stop_graph(tmp_path, state, kind)
    assert len(outcomes) == len(NODES)
    _assert_all_ok(outcomes)
    left = {o.node for o in outcomes if LEFT_WITHOUT_TEARDOWN in (tmp_path / f"{o.node}.log").read_text()}
    if state == "lockstep":
        # The suspended controller never acknowledges the shutdown announcement every node makes
        # on the readiness topic, which it reads, so every node stopped beside it leaves without
        # the DDS teardown, which could block on it (nodes.runtime.shutdown).
        assert left >= set(NODES) - {"trigger_controller"}, left
    else:
        # Nobody is suspended: every node tears down. With Fast DDS's 3 s writer heartbeat every
        # node of every run left without it (acknowledgements came after the 0.6 s wait);
        # config/fastdds/graph.xml sets 100 ms.
        assert not left, left


@pytest.mark.skipif(not os.environ.get("SELFTRIG_SOAK_CYCLES"), reason="soak loop: set SELFTRIG_SOAK_CYCLES=N")
def test_shutdown_soak(tmp_path):
    """N start/stop cycles over every (state, signal) pair; counts to build/shutdown_soak.json."""
    cycles = int(os.environ["SELFTRIG_SOAK_CYCLES"])
    combos = list(itertools.product(STATES, SIGNALS))
    outcomes: list[Outcome] = []
    started = time.monotonic()
    for cycle in range(cycles):
        state, kind = combos[cycle % len(combos)]
        workdir = tmp_path / f"cycle{cycle:03d}"
        batch = stop_startup(workdir, kind) if state == "startup" else stop_graph(workdir, state, kind)
        outcomes += batch
        bad = [o for o in batch if not o.ok]
        slowest = max((o.seconds or 0.0) for o in batch)
        print(f"cycle {cycle:3d} {state:8s} {kind:7s}: {len(batch) - len(bad)}/{len(batch)} ok, "
              f"slowest {slowest:.3f} s", flush=True)
        for outcome in bad:
            print(outcome.describe(), flush=True)
    times = sorted(o.seconds for o in outcomes if o.seconds is not None and o.signal in SIGNALS)
    summary = {
        "cycles": cycles, "wall_s": round(time.monotonic() - started, 1), "node_stops": len(outcomes),
        "ok": sum(o.ok for o in outcomes), "failed": [asdict(o) for o in outcomes if not o.ok],
        "exit_s": {"median": times[len(times) // 2], "p95": times[int(0.95 * (len(times) - 1))], "max": times[-1]},
        "load_average": os.getloadavg(),
    }
    out = Path(os.environ.get("SELFTRIG_SOAK_JSON", REPO / "build" / "shutdown_soak.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "failed"}), flush=True)
    _assert_all_ok(outcomes)


def test_nodes_die_with_a_killed_launcher(tmp_path):
    """SIGKILL the launcher (no ``finally`` runs): every node it started ends on its own
    (PR_SET_PDEATHSIG), so nothing lingers in the domain of the next run."""
    import sys

    script = ("import sys, time\n"
              "from pathlib import Path\n"
              "from selftrig_ros.launcher import Graph\n"
              f"graph = Graph(domain_id=89, log_dir=Path({str(tmp_path)!r}))\n"
              "graph.start()\n"
              "print(' '.join(str(p.process.pid) for p in graph.processes.values()), flush=True)\n"
              "time.sleep(120)\n")
    launcher = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                                stdin=subprocess.DEVNULL)
    try:
        pids = [int(p) for p in launcher.stdout.readline().split()]
        assert len(pids) == 4, pids
        launcher.kill()
        launcher.wait(timeout=10)
        deadline = time.monotonic() + 15.0
        while any(Path(f"/proc/{pid}").exists() and "Z" not in _state(pid) for pid in pids):
            assert time.monotonic() < deadline, f"nodes {[p for p in pids if Path(f'/proc/{p}').exists()]} outlived it"
            time.sleep(0.05)  # polling other processes' exit: no event to wait on
    finally:
        if launcher.poll() is None:
            launcher.kill()


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return "Z"
