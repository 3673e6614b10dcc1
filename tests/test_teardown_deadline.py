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
