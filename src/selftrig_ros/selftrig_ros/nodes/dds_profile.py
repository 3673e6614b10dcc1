"""The Fast DDS settings of a node process: the shipped profiles, chosen from the environment.

Every node's writers heartbeat every 100 ms (config/fastdds/graph.xml), and the recorder takes
its data over UDP only, never shared memory (config/fastdds/recorder*.xml); each file says why,
README "Stopping" has the measurements. The choice is a function of the environment alone, made
before the first participant exists (nodes.runtime.init_without_signal_handlers), so ``ros2
run``, ``ros2 launch`` and the launcher behave the same. A user who configures Fast DDS (a
profiles file, FASTDDS_BUILTIN_TRANSPORTS) or chooses another RMW is left alone.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from selftrig_ros.core.paths import fast_dds_profiles_dir

#: Where Fast DDS 2.x (the first) and 3.x (the second) look for a profiles file, and the variable
#: that chooses its built-in transports: with any of them set, the user configures Fast DDS.
PROFILES_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
TRANSPORTS_ENV = "FASTDDS_BUILTIN_TRANSPORTS"
RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
LOCALHOST_ONLY_ENV = "ROS_LOCALHOST_ONLY"
STATIC_PEERS_ENV = "ROS_STATIC_PEERS"
LOOPBACK = "127.0.0.1"

GRAPH_PROFILE = "graph.xml"
RECORDER_PROFILE = "recorder.xml"
RECORDER_LOCALHOST_PROFILE = "recorder_localhost.xml"


def discovery_range(environ: Mapping[str, str]) -> str:
    """The discovery range rcl takes from ``environ``: ROS_AUTOMATIC_DISCOVERY_RANGE (upper
    case), else LOCALHOST when the deprecated ROS_LOCALHOST_ONLY is 1, else SUBNET (Jazzy's
    default)."""
    value = environ.get(RANGE_ENV, "").strip().upper()
    if value:
        return value
    return "LOCALHOST" if environ.get(LOCALHOST_ONLY_ENV, "").strip() == "1" else "SUBNET"


def fast_dds_environment(environ: Mapping[str, str], *, recorder: bool,
                         profiles_dir: Path | None = None) -> dict[str, str | None]:
    """The environment variables a node process sets before creating its participant.

    Parameters
    ----------
    environ
        The process environment (not modified).
    recorder
        True for the recorder (UDP only), False for every other node.
    profiles_dir
        The directory of the shipped profiles (default: the package's config/fastdds).

    Returns
    -------
    dict
        Variables to set (None: to unset): empty when the user configured Fast DDS or chose
        another RMW. For the recorder under LOCALHOST discovery also the range (SUBNET), the
        static peer 127.0.0.1, and ROS_LOCALHOST_ONLY unset, since the RMW would otherwise add
        shared memory (recorder_localhost.xml explains); with static peers of the user's under
        LOCALHOST the recorder keeps shared memory (a loopback-only recorder could not reach them).
    """
    if not environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp").strip().startswith("rmw_fastrtps"):
        return {}
    if any(environ.get(name, "").strip() for name in (*PROFILES_ENV, TRANSPORTS_ENV)):
        return {}
    directory = fast_dds_profiles_dir() if profiles_dir is None else profiles_dir
    scope = discovery_range(environ)
    if not recorder or scope == "OFF":
        return {PROFILES_ENV[0]: str(directory / GRAPH_PROFILE)}
    if scope != "LOCALHOST":
        return {PROFILES_ENV[0]: str(directory / RECORDER_PROFILE)}
    if environ.get(STATIC_PEERS_ENV, "").strip():
        # LOCALHOST with static peers on other hosts: a loopback-only recorder could not reach them.
        return {PROFILES_ENV[0]: str(directory / GRAPH_PROFILE)}
    changes: dict[str, str | None] = {PROFILES_ENV[0]: str(directory / RECORDER_LOCALHOST_PROFILE),
                                      RANGE_ENV: "SUBNET", STATIC_PEERS_ENV: LOOPBACK}
    if LOCALHOST_ONLY_ENV in environ:
        changes[LOCALHOST_ONLY_ENV] = None  # unset: rcl honours a 1, and warns about any value
    return changes


def apply_fast_dds_environment(*, recorder: bool, environ=None) -> dict[str, str | None]:
    """Set :func:`fast_dds_environment` in ``environ`` (default ``os.environ``, which Fast DDS
    reads when the first participant is created); returns what was set."""
    target = os.environ if environ is None else environ
    changes = fast_dds_environment(target, recorder=recorder)
    for name, value in changes.items():
        if value is None:
            target.pop(name, None)
        else:
            target[name] = value
    return changes
