"""The main loop of every node: signals, bounded spinning, ordered shutdown (ros2/demos skeleton)."""

from __future__ import annotations

import contextlib
import faulthandler
import fcntl
import functools
import gc
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from selftrig_ros.core.errors import SelftrigError
from selftrig_ros.nodes.dds_profile import apply_fast_dds_environment


class RunComplete(Exception):
    """Raised from a callback when the node has finished its work (the plant reached `duration`)."""


SPIN_PERIOD = 0.1
"""Longest wall time [s] between two checks for a pending SIGINT/SIGTERM."""

STOP_LIMIT = 3.0
"""Wall seconds from the first SIGINT/SIGTERM to the end of the process before the stop watchdog
dumps every thread's stack to stderr and ends the process with exit code 1 (a clean stop takes
~0.3 s; ros2 launch escalates to SIGTERM after 5 s, the launcher after 10 s)."""

#: The first SIGINT/SIGTERM (its number), or None. A plain module attribute, set from the signal
#: handler without any lock: a Python signal handler can be interrupted by the next signal's
#: handler (Ctrl-C on ros2 launch delivers two SIGINTs microseconds apart: the terminal's and
#: launch's), so a handler that takes a lock (threading.Event.set does) can wait forever for the
#: lock held by the handler it interrupted, and from then on every SIGINT/SIGTERM handler blocks
#: behind it: the node ignores both until SIGKILL.
_stop_signal: int | None = None
#: True while the node is being built (imports, model files, torch): a signal then raises
#: KeyboardInterrupt at once instead of waiting for the spin loop (``run_node`` exits 0).
_interrupt_startup = False
_watchdog_fds: tuple[int, int] | None = None


def _request_stop(signum, _frame) -> None:
    global _stop_signal
    if _stop_signal is None:
        _stop_signal = signum
    if _interrupt_startup:
        raise KeyboardInterrupt


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM arrived (after :func:`install_stop_signals`)."""
    return _stop_signal is not None


def _stop_watchdog(read_fd: int) -> None:
    """Arm the stop watchdog on the first signal byte written by the C-level signal handler.

    This runs in its own thread, so it arms even while the main thread is blocked in C (rcl, DDS,
    a blocking call in a callback), where the Python-level handler cannot run.
    """
    while True:
        try:
            data = os.read(read_fd, 64)
        except InterruptedError:
            continue
        except OSError:
            return
        if not data:
            return
        if any(byte in (signal.SIGINT, signal.SIGTERM) for byte in data):
            faulthandler.dump_traceback_later(STOP_LIMIT, exit=True)
            return


def install_stop_signals(*, interrupt_startup: bool = True) -> None:
    """SIGINT and SIGTERM set a flag that the spin loops check between bounded spins.

    rclpy's own C-level handlers shut the context down from inside the signal; here a signal
    that arrived while the node was starting or spinning left the process hanging in about 1 of
    10 trials (SIGINT and SIGTERM both ignored from then on). Raising KeyboardInterrupt from a
    Python handler instead ends the node at once, but at any bytecode, including inside the
    recorder's write callback, where it can cut an MCAP record in half (test_recorder once read
    back a truncated bag after a clean exit 0). A flag checked every :data:`SPIN_PERIOD` ends
    the node within 0.1 s, between callbacks. The flag is a plain attribute, not a lock-taking
    ``threading.Event`` (see :data:`_stop_signal`).

    Until :func:`spin_until_stopped` starts, with ``interrupt_startup``, a signal raises
    KeyboardInterrupt instead (nothing is half-written yet; building a node can take seconds,
    e.g. importing torch), which :func:`run_node` turns into a clean exit 0.

    Every stop is bounded: the first SIGINT/SIGTERM also arms a watchdog (a thread woken through
    ``signal.set_wakeup_fd``, then ``faulthandler.dump_traceback_later``) that, if the process
    is still alive :data:`STOP_LIMIT` seconds later, writes the stack of every thread to stderr
    and exits with code 1: a hang then says where it is instead of waiting for SIGKILL.

    SIGQUIT writes the stack of every thread to stderr (faulthandler, at C level, so it works
    while the main thread is blocked in rcl or DDS): the launcher sends it to a node that did not
    stop on SIGINT and SIGTERM, so its log shows where it hung.
    """
    global _stop_signal, _interrupt_startup, _watchdog_fds
    faulthandler.register(signal.SIGQUIT, all_threads=True)
    _stop_signal = None
    _interrupt_startup = interrupt_startup
    if _watchdog_fds is None:
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        _watchdog_fds = (read_fd, write_fd)
        threading.Thread(target=_stop_watchdog, args=(read_fd,), name="selftrig-stop-watchdog", daemon=True).start()
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    signal.set_wakeup_fd(_watchdog_fds[1], warn_on_full_buffer=False)


def init_without_signal_handlers(args: list[str] | None, *, interrupt_startup: bool = True,
                                 recorder: bool = False) -> None:
    """Stop signals (:func:`install_stop_signals`), the process's Fast DDS profile
    (nodes.dds_profile: UDP only for the ``recorder``), then rclpy.init."""
    install_stop_signals(interrupt_startup=interrupt_startup)
    apply_fast_dds_environment(recorder=recorder)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


#: The executors a node can spin on (its read-only ``executor`` parameter, nodes.parameters).
EXECUTORS = ("single", "events")


def make_executor(kind: str = "events", context=None):
    """The executor of a node: ``events`` (rclpy.experimental.EventsExecutor, the parameter
    file's choice) or ``single`` (rclpy's SingleThreadedExecutor).

    The EventsExecutor waits in C++ and dispatches each event directly, where the
    SingleThreadedExecutor rebuilds a wait set in Python on every wake-up, at a cost that grows
    with the node's entities: with the /clock and 50 Hz streams that every node receives, one
    robot's graph took 0.44 core at real time with ``single`` and 0.22 with ``events`` (steady
    state, measured side by side; benchmarks/bench_fleet.py for fleets). It is experimental in
    Jazzy, and three things had to change for it: a sim-time timer due exactly at an instant where
    the plant holds the clock did not fire (the reference generator is now driven by the /clock
    messages, not by a timer); an exception raised in a callback is logged and swallowed (so
    callbacks are wrapped with :func:`relay_errors` and :func:`spin_once` raises the error from
    the spin loop, under either executor); waking it after its shutdown could hang (so
    :func:`shutdown` detaches the node first).
    """
    if kind == "events":
        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor {kind!r} is not one of {', '.join(EXECUTORS)}")


def relay_errors(node, callback: Callable) -> Callable:
    """``callback`` that keeps the first exception it raises on ``node.callback_error``.

    The executor then never sees it; :func:`spin_once` raises it after the spin in which it
    happened, so :class:`RunComplete`, a start-up timeout or a bug ends the node the same way
    under any executor. Once an error is kept, further callbacks of the node do nothing.

    Once a stop is requested, callbacks do nothing either, unless the node ``drains_after_stop``
    (the recorder, which writes what is still queued). New work after SIGINT/SIGTERM is at best
    wasted, and at worst it blocks the stop: rclpy's ``publish`` holds the GIL while it is in DDS,
    so neither the stop flag nor the stop watchdog can act until it returns. A controller resumed
    after its peers had left while it was suspended (test_shutdown, the lockstep wait) once spent
    over 1.5 s in the ``publish`` of a decision nobody would read.
    """
    @functools.wraps(callback)  # keeps the signature rclpy inspects (message info or not)
    def relayed(*args):
        if getattr(node, "callback_error", None) is not None:
            return None
        if stop_requested() and not getattr(node, "drains_after_stop", False):
            return None
        try:
            return callback(*args)
        except BaseException as exc:  # noqa: BLE001 - every error ends the node, from the spin loop
            node.callback_error = exc
            return None
    return relayed


def spin_once(executor, timeout_sec: float) -> None:
    """One bounded spin; raises the error a callback of one of the executor's nodes kept."""
    executor.spin_once(timeout_sec=timeout_sec)
    for node in executor.get_nodes():
        error = getattr(node, "callback_error", None)
        if error is not None:
            node.callback_error = None
            raise error


def spin_until_stopped(executor, *, deadline: float = math.inf) -> None:
    """Spin ``executor`` until SIGINT/SIGTERM, its context shuts down or ``deadline`` (monotonic).

    Every wait is bounded by :data:`SPIN_PERIOD`; from here on a signal only sets the flag, so
    it never interrupts a callback. An error kept by :func:`relay_errors` is raised here.
    """
    global _interrupt_startup
    _interrupt_startup = False
    if stop_requested():
        return
    while executor.context.ok() and not stop_requested():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        spin_once(executor, min(SPIN_PERIOD, remaining))


#: How long the DDS teardown at the end of :func:`shutdown` (the nodes, and with the last one the
#: DDS participant) may take [wall s] before the process ends without the rest of it
#: (:class:`NativeExitTimer`, which ends it 0.1 s after its message). A clean one takes ~0.15 s here.
DDS_TEARDOWN_LIMIT = 0.4
#: What a node writes to stderr when its DDS teardown ran out of :data:`DDS_TEARDOWN_LIMIT`
#: (libc's ``perror`` appends ": Success").
TEARDOWN_CUT_MESSAGE = (f"[selftrig] the DDS teardown was still running after {DDS_TEARDOWN_LIMIT:g} s "
                        "(Fast-DDS issue 6513): leaving without the rest of it")


class NativeExitTimer:
    """Ends the process with an exit code after a delay, from a thread that runs no Python.

    The DDS participant's deletion can spin in Fast DDS 2.14 (eProsima/Fast-DDS#6513): rmw's
    ``destroy_participant`` calls ``DomainParticipant::set_listener(nullptr)`` with its default
    infinite timeout, which overflows into a wait that returns at once, so the call busy-loops
    holding the participant's listener mutex until the discovery callback in flight (a peer
    leaving at the same moment) has left; that callback needs the same mutex to leave, so under
    load the two can spin for seconds (native stack of a node at 1 s: the main thread in
    ``set_listener`` -> ``steady_clock::now``, a receive thread in
    ``MyRTPSParticipantListener::onWriterDiscovery`` -> ``pthread_mutex_lock``). It holds the
    GIL throughout (rclpy's ``destroy_when_not_in_use``), so no Python thread, signal handler or
    the stop watchdog's own code can act, and faulthandler's timer can only exit with 1.

    Two POSIX timers with ``SIGEV_THREAD`` notification call libc functions directly, each in a
    thread glibc starts at its expiry: first ``perror(message)`` (stderr is unbuffered), then,
    ``message_lead`` later, ``_exit(code)`` (the sigval argument is the message pointer and the
    code, respectively). The two threads are not ordered otherwise, so a process starved for
    longer than the lead can end without the message (measured: a 10 ms lead lost it once at a
    load average of 7 on two cores); the exit itself does not depend on it. :meth:`cancel`
    deletes them. Linux (glibc) only; elsewhere, or when libc refuses, :meth:`arm` returns False
    and the stop watchdog remains the bound.
    """

    _SIGEV_THREAD = 2
    _CLOCK_MONOTONIC = 1

    def __init__(self) -> None:
        self._timers: list = []
        self._keep: list = []  # the message buffer and the sigevents, alive while armed

    def arm(self, delay: float, code: int, message: str, message_lead: float = 0.1) -> bool:
        """Print ``message`` ``delay`` wall seconds from now and exit with ``code`` ``message_lead``
        seconds after that, unless cancelled."""
        import ctypes

        class Sigval(ctypes.Union):
            _fields_ = [("sival_int", ctypes.c_int), ("sival_ptr", ctypes.c_void_p)]

        class Thread(ctypes.Structure):
            _fields_ = [("function", ctypes.c_void_p), ("attributes", ctypes.c_void_p)]

        class Notification(ctypes.Union):
            _fields_ = [("pad", ctypes.c_int * 12), ("thread", Thread)]

        class Sigevent(ctypes.Structure):
            _fields_ = [("value", Sigval), ("signo", ctypes.c_int), ("notify", ctypes.c_int),
                        ("notification", Notification)]

        class Timespec(ctypes.Structure):
            _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]

        class Itimerspec(ctypes.Structure):
            _fields_ = [("interval", Timespec), ("value", Timespec)]

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            functions = (libc.perror, libc._exit)
            create, settime = libc.timer_create, libc.timer_settime
        except (OSError, AttributeError):
            return False
        text = ctypes.create_string_buffer(message.encode())
        self._keep.append(text)
        for function, value, after in ((functions[0], Sigval(sival_ptr=ctypes.addressof(text)), delay),
                                       (functions[1], Sigval(sival_int=int(code)), delay + message_lead)):
            event = Sigevent(value=value, notify=self._SIGEV_THREAD)
            event.notification.thread.function = ctypes.cast(function, ctypes.c_void_p)
            timer = ctypes.c_void_p()
            if create(self._CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) != 0:
                self.cancel()
                return False
            self._timers.append(timer)
            self._keep.append(event)
            whole = int(after)
            expiry = Itimerspec(value=Timespec(whole, int((after - whole) * 1e9)))
            if settime(timer, 0, ctypes.byref(expiry), None) != 0:
                self.cancel()
                return False
        return True

    def cancel(self) -> None:
        """Delete the timers (nothing happens any more)."""
        import ctypes

        delete = ctypes.CDLL(None).timer_delete
        for timer in self._timers:
            delete(timer)
        self._timers.clear()
        self._keep.clear()


#: At shutdown, how long a node waits for its readers to acknowledge what it sent [s]: a
#: writer destroyed with unacknowledged samples takes them along, and a recorder that is behind
#: (a loaded machine) then lacks the last estimates and schedules of the run. Within the 1 s a
#: stop may take.
SHUTDOWN_ACK_LIMIT = 0.6
#: How long the acknowledgement wait may overrun :data:`SHUTDOWN_ACK_LIMIT` inside DDS before the
#: process leaves without it (:func:`shutdown`) [s].
ACK_WAIT_OVERRUN = 0.1
#: What a node writes to stderr then (libc's ``perror`` appends ": Success").
ACK_WAIT_CUT_MESSAGE = (f"[selftrig] the wait for the readers' acknowledgements was still blocked in DDS after "
                        f"{SHUTDOWN_ACK_LIMIT + ACK_WAIT_OVERRUN:g} s: leaving without the DDS teardown")


def wait_for_all_acked(publishers, timeout: float, *, interruptible: bool = True) -> list[str]:
    """Wait until every reliable reader acknowledged what ``publishers`` sent, at most ``timeout``
    wall seconds in all, in slices of :data:`SPIN_PERIOD`; a SIGINT/SIGTERM ends the wait at once
    unless ``interruptible`` is False (the wait at shutdown, which a signal started).

    For waits inside a callback (the plant's last samples): ``publisher.wait_for_all_acked``
    blocks in DDS and the stop flag is not looked at meanwhile. Returns the topics of the
    publishers still waiting (empty when all were acknowledged).
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    pending = list(publishers)
    while pending and not (interruptible and stop_requested()):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        if pending[0].wait_for_all_acked(Duration(seconds=min(SPIN_PERIOD, remaining))):
            pending.pop(0)
    return [publisher.topic_name for publisher in pending]


def shutdown(executor, nodes: list, code: int = 0) -> bool:
    """Tear down in the order rclpy itself uses (its global executor, ros2/demos' composition
    demos): ``executor.shutdown()``, then the nodes, then the context; each step bounded.

    First ``node.close_outputs()`` (when the node has one: the recorder's bag) runs; then every
    node announces its readiness declaration once more (``node.readiness``, when it has one: every
    node of a run reads that topic), and its readers get :data:`SHUTDOWN_ACK_LIMIT` (for all the
    nodes together) to acknowledge what they sent. When a reader did not acknowledge in time, the
    DDS teardown is left out and False is returned: the caller then ends the process with
    :func:`exit_without_teardown`. Each ``wait_for_all_acked`` slice should return within its
    timeout, but one blocked in DDS for seconds, holding the GIL, beside peers that had left
    without their teardown next to a suspended node (the controller resumed last in the lockstep
    state of tests/test_shutdown.py, in a clean-clone CI run: the test's dump after its 1 s
    deadline in ``publisher.wait_for_all_acked``): so the announcement and the wait run under a :class:`NativeExitTimer`
    too, which ends the process with ``code`` :data:`ACK_WAIT_OVERRUN` after the limit, the
    outputs already closed.
    The announcement makes every participant of the run a reader to hear from, not only those of
    the node's own data: the DDS teardown writes to every participant (below), so a node whose
    data nobody frozen reads (the reference generator beside a frozen controller) blocked in it
    too. A reader that does not acknowledge may
    not be reading at all (a process suspended with SIGSTOP or Ctrl-Z), and Fast DDS's
    shared-memory transport can then block a sender: when it (re)opens the port of a listener
    that stopped answering it runs a health check of up to 1 s, holding the port's interprocess
    mutex, and destroying an entity writes (rmw's graph update on ros_discovery_info). The
    teardown took more than 3 s in three nodes at once beside a suspended controller (CI, the
    lockstep state of tests/test_shutdown.py; stacks in Node.destroy_node). Left out, the DDS
    participant's shared-memory files are removed by the next participant that finds them
    orphaned, and the other participants drop it when its lease runs out.

    The DDS teardown itself (destroying the nodes and the context) is bounded by
    :data:`DDS_TEARDOWN_LIMIT`: when Fast DDS spins in it (:class:`NativeExitTimer` explains) the
    process writes :data:`TEARDOWN_CUT_MESSAGE` and ends with ``code``, as the caller would have:
    by then every reader has acknowledged and the outputs are closed, so nothing is lost; the
    other participants drop this one when its lease runs out. So this is the teardown of a node's
    own process (:func:`run_node`), never of nodes hosted in a process with other work (a test):
    the timer would end that process too.

    ``executor.shutdown()`` destroys the executor's guard conditions (its wake-up and its SIGINT
    guard condition) and drops its suspended callback generator. Without it they were left to
    the garbage collector, and ``Executor.__del__`` runs ``self._sigint_gc.destroy()``: when the
    collector finalised that guard condition first (the order of finalisers inside a reference
    cycle is undefined, and the suspended generator makes the executor one), it raised
    ``InvalidHandle: cannot use Destroyable because destruction was requested``, printed as
    ``Exception ignored in: <function Executor.__del__ ...>``. Destroying the context here (not
    at interpreter exit) also takes the DDS participant down while the stop watchdog watches.
    """
    global _interrupt_startup
    _interrupt_startup = False
    context = executor.context if executor is not None else rclpy.utilities.get_default_context()
    unacknowledged: list[str] = []
    for node in nodes:
        close_outputs = getattr(node, "close_outputs", None)
        if close_outputs is not None:
            close_outputs()
    if nodes and context.ok():
        sys.stdout.flush()
        sys.stderr.flush()
        bound = NativeExitTimer()
        bound.arm(SHUTDOWN_ACK_LIMIT + ACK_WAIT_OVERRUN, code, ACK_WAIT_CUT_MESSAGE)
        try:
            for node in nodes:
                readiness = getattr(node, "readiness", None)
                if readiness is not None:
                    readiness.announce()
            unacknowledged = wait_for_all_acked([p for node in nodes for p in node.publishers], SHUTDOWN_ACK_LIMIT,
                                                interruptible=False)
        finally:
            bound.cancel()
    if unacknowledged:
        nodes[0].get_logger().warning(
            f"a reader of {unacknowledged[0]} did not acknowledge within {SHUTDOWN_ACK_LIMIT} s (not reading: "
            "a suspended process?): leaving without the DDS teardown, which could block on it")
        return False
    if executor is not None:
        for node in nodes:
            # Detach first: destroy_node() ends by waking the node's executor, and waking an
            # EventsExecutor that is shut down hung until the stop watchdog's 3 s once in five
            # rounds of the graph tests (a reference generator; stack: Node.destroy_node ->
            # _wake_executor).
            node.executor = None
        executor.shutdown(timeout_sec=SPIN_PERIOD)
    sys.stdout.flush()
    sys.stderr.flush()
    deadline = NativeExitTimer()
    deadline.arm(DDS_TEARDOWN_LIMIT, code, TEARDOWN_CUT_MESSAGE)
    for node in nodes:
        node.destroy_node()
    context.try_shutdown()
    context.destroy()
    deadline.cancel()
    # Everything with an effect outside the process is closed now. What is left is interpreter
    # exit, whose final garbage collections walk every object torch created: 0.36-0.51 s of the
    # 1 s a stop may take (measured on this 2-core machine, torch imported), 0.14-0.18 s when
    # the survivors are frozen out of them.
    gc.freeze()
    return True


#: Where Fast DDS keeps its shared-memory files (Linux), and how long ago a dead participant's
#: segment must have been created before a starting node removes it [s].
SHM_DIRECTORY = Path("/dev/shm")
ORPHANED_SEGMENT_MIN_AGE = 60.0
#: A participant's segment is ``fastrtps_<16 characters>``; its owner holds a lock on the
#: ``_el`` (or ``_sl``) file beside it for as long as it lives (what ``fastdds shm clean`` tests).
_SEGMENT_LOCK = re.compile(r"^fastrtps_[0-9a-z]{16}_(el|sl)$")


def remove_orphaned_segments(directory: Path = SHM_DIRECTORY, *, min_age: float = ORPHANED_SEGMENT_MIN_AGE,
                             now: float | None = None) -> int:
    """Remove the shared-memory segments of Fast DDS participants that ended without the DDS
    teardown; returns how many segments were removed.

    :func:`exit_without_teardown` leaves its participant's segment (512 KiB, and its lock file)
    in ``directory``, and Fast DDS does not remove it later: 3876 of them, 2.1 GB, had piled up
    in /dev/shm on the development machine. This does for segments what ``fastdds shm clean``
    does: a segment whose lock file nobody holds has no owner. Only segments created more than
    ``min_age`` seconds ago (by the lock file's mtime) are touched, so that one being created
    right now is safe, and segment names are random, never reused. Ports are left alone: their
    names are reused by new participants. Errors (another node removing the same file, no such
    directory) only skip the file.
    """
    try:
        names = os.listdir(directory)
    except OSError:
        return 0
    now = time.time() if now is None else now
    removed = 0
    for name in names:
        if not _SEGMENT_LOCK.match(name):
            continue
        lock = directory / name
        try:
            if now - lock.stat().st_mtime < min_age:
                continue
            with open(lock, "ab") as handle:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises while the owner lives
        except OSError:
            continue
        for path in (directory / name[:-3], lock):
            with contextlib.suppress(OSError):
                path.unlink()
        removed += 1
    return removed


def exit_without_teardown(code: int) -> None:
    """End the process now with ``code`` (after :func:`shutdown` returned False): flush stdio and
    ``os._exit``, so that neither rclpy's finalisers nor DDS run their teardown."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def hosted_namespaces(args: list[str] | None) -> tuple[str, ...] | None:
    """The absolute namespaces after ``--namespaces`` in ``args`` (sys.argv when None), or None.

    A fleet runs one process per kind of robot node instead of one per robot (launcher.plan_graph):
    ``particle_filter --namespaces /robot1 /robot2 --ros-args ...`` hosts two particle filters,
    each with its own parameters, topics, clock and diagnostics, on one executor and one DDS
    participant.

    Raises
    ------
    ParameterError
        The option without a namespace, a namespace given twice, or one that is not absolute.
    """
    from rclpy.utilities import remove_ros_args

    from selftrig_ros.launcher import NAMESPACES_OPTION
    from selftrig_ros.nodes.parameters import ParameterError

    plain = remove_ros_args(args=list(sys.argv if args is None else args))[1:]
    if NAMESPACES_OPTION not in plain:
        return None
    namespaces = tuple(plain[plain.index(NAMESPACES_OPTION) + 1:])
    bad = [ns for ns in namespaces if not ns.startswith("/") or ns.startswith("//")]
    if not namespaces or bad or len(set(namespaces)) != len(namespaces):
        raise ParameterError(f"{NAMESPACES_OPTION} needs distinct absolute namespaces (/robot1 /robot2 ...), "
                             f"got {list(namespaces)}")
    return namespaces


def run_node(node_factory: Callable[..., Node], args: list[str] | None = None, *, deadline: float = math.inf,
             interrupt_startup: bool = True, finish: Callable[[Any, Any], None] | None = None,
             hostable: bool = False, recorder: bool = False) -> int:
    """The ros2/demos (demo_nodes_py, Jazzy) main skeleton; returns the process exit code.

    SIGINT and SIGTERM end the spin loop between callbacks (:func:`install_stop_signals`), or
    the start-up at once (unless ``interrupt_startup`` is False: the recorder, whose start-up
    creates the bag, then only notes the signal): a clean exit with code 0. :class:`RunComplete`
    raised from a callback also ends the node with 0, as does ``deadline`` (monotonic s).
    ``finish(node, executor)`` runs after a stop, before the shutdown (the recorder writes what
    is still queued). Invalid parameters (:class:`ParameterError`) or other start-up errors
    (model files, an existing bag path, ...) are logged and give exit code 1.

    With ``hostable`` (the robot nodes) the process builds one node per namespace of
    :func:`hosted_namespaces` (``node_factory(namespace=...)``) on one executor, that of the
    first node's ``executor`` parameter; an error of any of them ends the process.

    ``recorder`` chooses the recorder's Fast DDS profile (nodes.dds_profile).
    """
    nodes: list[Node] = []
    executor = None
    code = 0
    try:
        orphaned = remove_orphaned_segments()
        init_without_signal_handlers(args, interrupt_startup=interrupt_startup, recorder=recorder)
        namespaces = hosted_namespaces(args) if hostable else None
        if namespaces is None:
            nodes.append(node_factory())
        for namespace in namespaces or ():
            nodes.append(node_factory(namespace=namespace))
        if orphaned:
            nodes[0].get_logger().info(f"removed {orphaned} shared-memory segments of DDS participants that ended "
                                       "without the DDS teardown")
        executor = make_executor(nodes[0].get_parameter("executor").value)
        for node in nodes:
            executor.add_node(node)
        spin_until_stopped(executor, deadline=deadline)
        if finish is not None:
            finish(nodes[0], executor)
    except (ExternalShutdownException, RunComplete, KeyboardInterrupt):
        pass
    except (SelftrigError, ValueError, OSError) as exc:
        # The node's own name (its module is named after it): the node may not exist yet.
        rclpy.logging.get_logger(node_factory.__module__.rsplit(".", 1)[-1]).error(f"{type(exc).__name__}: {exc}")
        code = 1
    finally:
        torn_down = shutdown(executor, nodes, code)
    if not torn_down:
        exit_without_teardown(code)
    return code
