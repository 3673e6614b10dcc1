"""Is every stream of a recorded run complete? Each topic's stamps in a bag against its sim-time schedule.

A run of the graph publishes two kinds of streams (topics.TOPICS):

* grid streams, one sample per instant of a fixed sim-time grid from t = 0 to the end of the run:
  /clock (``clock_rate``), robot/pose (``pose_rate``), reference/pose and reference/twist (the
  generator's ``rate``);
* transmission streams, one sample per transmission instant t_i: selftrig/true_error (every
  transmission, also lost ones: it defines the instants), selftrig/measurement or
  selftrig/transmission_lost (exactly one of the two), cmd_vel, selftrig/estimate, selftrig/tau,
  and selftrig/next_transmission (the initial schedule at 0 plus one schedule per transmission).

:func:`check_streams` reads a bag (bagio, an independent rosbags reader) and reports, per topic,
the samples expected, recorded, missing and repeated. A run is complete when every report is.
It also reports transmissions that were not scheduled (the plant fell back to its fallback
interval: a lost or late schedule), and compares the transmission instants in the bag with the
plant's own count in its last /diagnostics (when recorded): the transmission streams are checked
against the recorded selftrig/true_error, so samples of every one of them lost together would
otherwise look consistent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from selftrig_ros.bagio import bag_topics, read_bag
from selftrig_ros.topics import READINESS

NS_PER_S = 1_000_000_000
TRANSMISSION_TOPICS = ("selftrig/true_error", "selftrig/measurement|selftrig/transmission_lost", "cmd_vel",
                       "selftrig/estimate", "selftrig/tau")


@dataclass(frozen=True)
class StreamReport:
    """One topic (or ``a|b`` for two topics that share one schedule) of one bag.

    Attributes
    ----------
    topic : relative topic name(s).
    expected : samples the schedule asks for.
    recorded : distinct expected stamps present in the bag.
    missing : the expected stamps absent from the bag [ns], in order.
    repeated : samples whose stamp was already recorded on the topic (a repeat is not a new sample).
    """

    topic: str
    expected: int
    recorded: int
    missing: tuple[int, ...]
    repeated: int

    @property
    def complete(self) -> bool:
        return not self.missing

    def describe(self) -> str:
        text = f"{self.topic}: {self.recorded} of {self.expected}"
        if self.missing and self.missing[0] < 0:
            text += f", {len(self.missing)} missing (stamps unknown)"
        elif self.missing:
            shown = ", ".join(f"{s / NS_PER_S:.3f}" for s in self.missing[:5])
            text += f", missing at {shown}{' ...' if len(self.missing) > 5 else ''} s"
        if self.repeated:
            text += f", {self.repeated} repeated"
        return text


@dataclass(frozen=True)
class StreamCheck:
    """Every stream of one bag, and the transmissions nobody scheduled."""

    reports: dict[str, StreamReport]
    transmissions: tuple[int, ...]
    unscheduled: tuple[int, ...]

    @property
    def complete(self) -> bool:
        return all(report.complete for report in self.reports.values())

    def describe(self) -> str:
        lines = [report.describe() for report in self.reports.values()]
        lines.append(f"transmissions: {len(self.transmissions)}, unscheduled: "
                     + (", ".join(f"{t / NS_PER_S:.3f}" for t in self.unscheduled) or "none"))
        return "\n".join(lines)


def _stamp(message) -> int:
    stamp = message.clock if hasattr(message, "clock") else (message.stamp if hasattr(message, "stamp")
                                                              else message.header.stamp)
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _grid(step_ns: int, end_ns: int) -> np.ndarray:
    return np.arange(0, end_ns + 1, step_ns, dtype=np.int64)


def _report(topic: str, expected: np.ndarray, stamps: list[int]) -> StreamReport:
    present = set(stamps)
    missing = tuple(int(s) for s in expected if int(s) not in present)
    return StreamReport(topic=topic, expected=int(expected.size), recorded=int(expected.size) - len(missing),
                        missing=missing, repeated=len(stamps) - len(present))


def _relative(topic: str, namespace: str) -> str:
    prefix = namespace.rstrip("/") + "/"
    return topic[len(prefix):] if topic.startswith(prefix) else topic.lstrip("/")


def check_streams(bag: Path | str, *, duration: float, namespace: str = "/", clock_rate: float = 100.0,
                  pose_rate: float = 50.0, reference_rate: float = 50.0) -> StreamCheck:
    """Per-topic completeness of a recorded run of ``duration`` sim seconds.

    Parameters
    ----------
    bag : rosbag2 directory (or its .mcap file) recorded with the contract topics.
    duration : the plant's ``duration`` [s]; grid streams are expected at every grid instant in
        [0, duration], transmission streams at every transmission instant.
    namespace : the robot's namespace (the bag stores fully qualified topic names), e.g. a
        fleet's ``/robot2``.
    clock_rate, pose_rate : the plant's parameters [Hz of sim time].
    reference_rate : the reference generator's ``rate`` [Hz of sim time].

    Returns
    -------
    StreamCheck with a report for every checked topic the bag has a connection for (a recording
    of some topics is checked on those); ``complete`` is False when any expected sample is not in
    the bag. Transmission instants come from selftrig/true_error (which must be recorded when any
    transmission stream is). The schedules expected are the initial one (stamp 0) and
    t_i + tau_i for every recorded selftrig/tau sample (without selftrig/tau, those recorded).

    Raises
    ------
    selftrig_ros.core.errors.BagFileError
        When the bag cannot be read.
    """
    stamps: dict[str, list[int]] = {}
    scheduled_by_tau: list[int] = []
    plant_transmissions = None  # the plant's own count, from its last /diagnostics
    for entry in read_bag(bag):
        topic = _relative(entry.topic, namespace)
        if topic == "diagnostics":
            for status in entry.message.status:
                # The robot's plant: in its namespace, or a fleet's plant above it (keys <robot>/...).
                if status.name == namespace.rstrip("/") + "/plant_sim":
                    key = "transmissions"
                elif status.name == "/plant_sim" and namespace.strip("/"):
                    key = namespace.strip("/") + "/transmissions"
                else:
                    continue
                counts = {kv.key: kv.value for kv in status.values}
                if key in counts:
                    plant_transmissions = int(counts[key])
            continue
        if topic in (READINESS.lstrip("/"), "selftrig/particles") or topic.endswith(("/odom", "/path")):
            continue
        stamp = _stamp(entry.message)
        stamps.setdefault(topic, []).append(stamp)
        if topic == "selftrig/tau":
            scheduled_by_tau.append(stamp + round(entry.message.vector.x * NS_PER_S))
    recorded = {_relative(topic, namespace) for topic in bag_topics(bag)}
    end_ns = round(duration * NS_PER_S)
    reports = {}
    for topic, rate in (("clock", clock_rate), ("robot/pose", pose_rate), ("reference/pose", reference_rate),
                        ("reference/twist", reference_rate)):
        if topic not in recorded:
            continue
        step_ns = round(NS_PER_S / rate)
        # The lockstep wait also publishes /clock at transmission instants: only the grid counts.
        got = [s for s in stamps.get(topic, []) if topic != "clock" or s % step_ns == 0]
        reports[topic] = _report(topic, _grid(step_ns, end_ns), got)
    transmissions = np.unique(np.asarray(stamps.get("selftrig/true_error", []), dtype=np.int64))
    if plant_transmissions is not None and plant_transmissions > transmissions.size:
        # Samples of every transmission topic lost together would look consistent: the plant's
        # count says how many instants there were (their stamps are unknown: reported as -1).
        reports["transmissions (plant_sim's count)"] = StreamReport(
            topic="transmissions (plant_sim's count)", expected=plant_transmissions,
            recorded=int(transmissions.size), missing=(-1,) * (plant_transmissions - transmissions.size), repeated=0)
    for spec in TRANSMISSION_TOPICS:
        if any(topic in recorded for topic in spec.split("|")):
            if "selftrig/true_error" not in recorded:
                raise ValueError(f"bag {bag}: {spec} is recorded but selftrig/true_error, which defines the "
                                 "transmission instants, is not")
            got = [s for topic in spec.split("|") for s in stamps.get(topic, [])]
            reports[spec] = _report(spec, transmissions, got)
    schedules = stamps.get("selftrig/next_transmission", [])
    if "selftrig/next_transmission" in recorded:
        expected = [0] + scheduled_by_tau if "selftrig/tau" in recorded else schedules
        reports["selftrig/next_transmission"] = _report("selftrig/next_transmission",
                                                        np.unique(np.array(expected, dtype=np.int64)), schedules)
    unscheduled = []
    future = np.unique(np.array([s for s in schedules if s > 0], dtype=np.int64))
    for previous, current in zip(transmissions[:-1], transmissions[1:]):
        index = np.searchsorted(future, previous, side="right")  # the first schedule after t_{i-1}
        if index == future.size or future[index] != current:
            unscheduled.append(int(current))
    return StreamCheck(reports=reports, transmissions=tuple(int(t) for t in transmissions),
                       unscheduled=tuple(unscheduled))
