"""nodes.runtime.NativeExitTimer: the bound on the DDS teardown, which holds the GIL while it spins.

Each case runs in its own interpreter: the timer ends the process. The blocking call is libc's
``sleep`` through ``ctypes.PyDLL``, which keeps the GIL held in C, as Fast DDS's spinning
``set_listener`` does (rclpy's node destruction): no Python thread or signal handler runs then.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from selftrig_ros.nodes.runtime import DDS_TEARDOWN_LIMIT, STOP_LIMIT

SCRIPT = """
import ctypes, sys
from selftrig_ros.nodes.runtime import NativeExitTimer
timer = NativeExitTimer()
assert timer.arm(float(sys.argv[1]), int(sys.argv[2]), "teardown cut", message_lead=float(sys.argv[4]))
if sys.argv[3] == "cancel":
    timer.cancel()
ctypes.PyDLL(None).sleep(2)  # in C with the GIL held
print("slept", flush=True)
"""


def _run(delay: float, code: int, mode: str, lead: float = 0.5) -> tuple[subprocess.CompletedProcess, float]:
    """(the process, its wall time [s]); ``lead`` between the message and the exit: the two timer
    threads are not ordered otherwise (NativeExitTimer), and a loaded machine can delay the first."""
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", SCRIPT, str(delay), str(code), mode, str(lead)],
                            capture_output=True, text=True, timeout=30)
    return result, time.monotonic() - started


@pytest.mark.parametrize("code", [0, 1, 7])
def test_the_timer_ends_a_process_blocked_in_c_with_the_code_and_says_so(code):
    result, _seconds = _run(0.2, code, "keep")
    assert result.returncode == code, result.stderr
    assert "teardown cut: Success" in result.stderr
    assert "slept" not in result.stdout  # cut inside the 2 s block


def test_a_cancelled_timer_does_nothing():
    result, seconds = _run(0.2, 7, "cancel")
    assert result.returncode == 0, result.stderr
    assert "slept" in result.stdout and "teardown cut" not in result.stderr
    assert seconds >= 2.0


def test_the_teardown_bound_leaves_room_before_the_stop_watchdog():
    # The acknowledgement wait (0.6 s) and the teardown bound end a stop before the watchdog's exit 1.
    from selftrig_ros.nodes.runtime import SHUTDOWN_ACK_LIMIT

    assert SHUTDOWN_ACK_LIMIT + DDS_TEARDOWN_LIMIT + 0.5 < STOP_LIMIT


SHUTDOWN_SCRIPT = """
import ctypes, sys, time
import rclpy
from selftrig_ros.nodes import runtime

class Publisher:
    topic_name = "/blocked"

    def wait_for_all_acked(self, timeout):
        if sys.argv[3] == "block":
            ctypes.PyDLL(None).sleep(3)  # in C with the GIL held, as the blocked DDS wait was
        return True

class Node:
    publishers = [Publisher()]

    def close_outputs(self):
        open(sys.argv[2], "w").write("closed")

    def destroy_node(self):
        pass

rclpy.init()
print("returned", runtime.shutdown(None, [Node()], int(sys.argv[1])), flush=True)
time.sleep(1.0)  # past the acknowledgement bound: a timer left armed would cut here
print("alive", flush=True)
"""


@pytest.mark.parametrize("mode", ["block", "return"])
def test_shutdown_bounds_an_acknowledgement_wait_blocked_in_c_after_closing_the_outputs(tmp_path, mode):
    from selftrig_ros.nodes.runtime import ACK_WAIT_CUT_MESSAGE, ACK_WAIT_OVERRUN, SHUTDOWN_ACK_LIMIT

    marker = tmp_path / "outputs"
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", SHUTDOWN_SCRIPT, "5", str(marker), mode], capture_output=True,
                            text=True, timeout=30)
    seconds = time.monotonic() - started
    assert marker.read_text() == "closed"  # the bag is closed before anything can be cut
    if mode == "block":
        assert result.returncode == 5, result.stderr
        assert f"{ACK_WAIT_CUT_MESSAGE}: Success" in result.stderr
        assert "returned" not in result.stdout
        assert seconds < 3.0  # cut at SHUTDOWN_ACK_LIMIT + ACK_WAIT_OVERRUN, not after the 3 s block
        assert SHUTDOWN_ACK_LIMIT + ACK_WAIT_OVERRUN + 0.1 < 1.0  # inside the 1 s a stop may take
    else:
        assert result.returncode == 0, result.stderr
        assert "returned True" in result.stdout and "alive" in result.stdout
        assert "acknowledgements" not in result.stderr
