"""The validation gate every received message passes (MessageGate).

:class:`MessageGate` checks every received message: finite values no larger than
:data:`selftrig_ros.nodes.messages.MAX_ABS_VALUE` in magnitude, the documented frame_id, the
stamp neither in the future (beyond ``max_future``) nor older than ``max_age`` relative to the
node clock, and a stamp earlier than the last accepted one on its topic: a restarted simulation
(the node clock went back too), which calls the node's reset hook, or else a replayed/reordered
message, which is rejected. Rejects are counted per (topic, reason) in /diagnostics and logged
with a throttled warning; a subscriber never raises. How far accepted stamps led the clock is in
/diagnostics too (``latency/clock_lead/<topic>/{mean_s,max_s}``).

How far ahead a receiver's clock may fall
-----------------------------------------
A receiver's clock is the latest /clock sample it took, and rclpy's time source takes /clock
best-effort with depth 1 (hard-coded in rclpy), while the data topics are reliable. Normally a
measurement leads the receiver's clock by less than one /clock period (here at most 6 ms of sim
time at 10x beside a one-core CPU hog). When /clock samples are lost, the lead grows until the
next sample arrives: with the recorder frozen for 1.5 s beside a hog, the particle filter's clock
read 19.21 s when the measurement of 19.324 s came (0.114 s, 11 ms of wall time at 10x). In
lockstep the plant publishes no /clock while it waits for the answer, so a receiver cannot wait
for its clock to catch up: a bound below the lag the transport can cause stops the run. The
receivers therefore admit :data:`RECEIVER_MAX_FUTURE_S` of sim time (100 ms of lost /clock at
10x); what the check is for, a publisher on another clock (wall-time stamps, about 1.7e9 s, in a
sim-time graph) or a corrupt stamp, is still rejected. The plant owns sim time and keeps a tight
bound (its clock never lags).
"""

from __future__ import annotations

import math
from typing import Callable, Iterable

from rclpy.node import Node

from selftrig_ros.nodes.diagnostics import Diagnostics
from selftrig_ros.nodes.messages import MAX_ABS_VALUE, NS_PER_S, stamp_ns

RECEIVER_MAX_FUTURE_S = 1.0
RECEIVER_MAX_FUTURE_HELP = ("reject stamps ahead of the node clock by more than this [sim s]; it covers the "
                            "lag of a clock whose best-effort /clock samples were lost (nodes.gate)")


class MessageGate:
    """Validates received messages against the node clock; counts and logs rejects.

    Parameters
    ----------
    node : the owning node (its clock is the reference unless ``now_ns`` is given).
    diagnostics : where received / rejected counts go.
    max_future : a stamp may lead the node clock by at most this [s] (the /clock and data
        messages travel on different topics, so a sample can overtake the clock tick, and lost
        /clock samples leave the clock behind: see the module docstring).
    max_age : a stamp may lag the node clock by at most this [s] (0 disables the check).
    on_time_reset : called with the topic when a stamp is earlier than the last accepted one on
        that topic *and* the node clock is earlier than when that one was accepted (the simulation
        restarted);
        the message is then accepted as the first one. A stamp going back while the clock did not
        is a replayed or reordered message: rejected (``out_of_order``), nothing is reset.
    now_ns : clock override (the plant judges stamps against the sim time it owns).
    """

    def __init__(self, node: Node, diagnostics: "Diagnostics", *, max_future: float, max_age: float,
                 on_time_reset: Callable[[str], None] | None = None,
                 now_ns: Callable[[], int] | None = None) -> None:
        self._node = node
        self._diagnostics = diagnostics
        self.max_future_ns = int(max_future * NS_PER_S)
        self.max_age_ns = int(max_age * NS_PER_S)
        self._on_time_reset = on_time_reset
        self._now_ns = now_ns or (lambda: node.get_clock().now().nanoseconds)
        # topic -> (stamp, node clock) of its last accepted message [ns].
        self._last_ns: dict[str, tuple[int, int]] = {}

    def accept(self, topic: str, header, values: Iterable[float], frame: str | None, *,
               allow_future: bool = False) -> int | None:
        """Stamp of ``header`` in ns when the message is valid, else None (rejected and counted).

        Parameters
        ----------
        topic : topic name for counters and logs.
        header : std_msgs/Header of the message.
        values : every float the node uses from the message (checked finite).
        frame : the documented frame_id, or None when the topic carries none.
        allow_future : skip the future check (schedules are stamped with a future instant).
        """
        self._diagnostics.received(topic)
        values = tuple(values)
        if not all(math.isfinite(v) for v in values):
            self.reject(topic, "non_finite", f"non-finite value in {values}")
            return None
        if any(abs(v) > MAX_ABS_VALUE for v in values):
            self.reject(topic, "out_of_range", f"a value exceeds {MAX_ABS_VALUE:g} in magnitude: {values}")
            return None
        if frame is not None and header.frame_id != frame:
            self.reject(topic, "wrong_frame", f"frame_id {header.frame_id!r}, expected {frame!r}")
            return None
        stamp = stamp_ns(header.stamp)
        now = self._now_ns()
        if not allow_future and stamp - now > self.max_future_ns:
            self.reject(topic, "future_stamp",
                        f"stamp {stamp / NS_PER_S:.6f} s is ahead of the clock {now / NS_PER_S:.6f} s")
            return None
        if not allow_future:
            self._diagnostics.latency(f"clock_lead/{topic.lstrip('/')}", max(stamp - now, 0) / NS_PER_S)
        if self.max_age_ns > 0 and now - stamp > self.max_age_ns:
            self.reject(topic, "stale_stamp",
                        f"stamp {stamp / NS_PER_S:.6f} s is older than {self.max_age_ns / NS_PER_S:g} s "
                        f"at clock {now / NS_PER_S:.6f} s")
            return None
        last, clock_then = self._last_ns.get(topic, (stamp, now))
        if stamp < last:
            # Compare clock with clock, not with the stamp: schedules are stamped in the future.
            if now >= clock_then:
                self.reject(topic, "out_of_order", f"stamp {stamp / NS_PER_S:.6f} s is earlier than the "
                            f"last accepted {last / NS_PER_S:.6f} s while the clock did not go back")
                return None
            self._diagnostics.count("time_resets")
            self._node.get_logger().warning(
                f"{topic}: time went backwards ({last / NS_PER_S:.6f} s -> {stamp / NS_PER_S:.6f} s); resetting")
            self._last_ns.clear()
            if self._on_time_reset is not None:
                self._on_time_reset(topic)
        self._last_ns[topic] = (stamp, now)
        return stamp

    def reject(self, topic: str, reason: str, detail: str) -> None:
        """Count a reject of ``topic`` for ``reason`` and log it (throttled)."""
        self._diagnostics.rejected(topic, reason, detail)
