"""nodes.runtime.remove_orphaned_segments: the shared-memory segments of dead DDS participants go, nothing else."""

from __future__ import annotations

import fcntl
import os

import pytest

pytest.importorskip("rclpy")

from selftrig_ros.nodes.runtime import remove_orphaned_segments  # noqa: E402

NOW = 1_000_000.0


def segment(directory, name: str, *, age: float, lock_suffix: str = "_el") -> tuple:
    data, lock = directory / name, directory / (name + lock_suffix)
    data.write_bytes(b"\0" * 64)
    lock.write_bytes(b"")
    os.utime(lock, (NOW - age, NOW - age))
    return data, lock


def test_only_old_segments_whose_lock_nobody_holds_are_removed(tmp_path):
    dead = segment(tmp_path, "fastrtps_0123456789abcdef", age=120.0)
    dead_shared = segment(tmp_path, "fastrtps_aaaaaaaaaaaaaaaa", age=120.0, lock_suffix="_sl")
    alive = segment(tmp_path, "fastrtps_fedcba9876543210", age=120.0)
    young = segment(tmp_path, "fastrtps_1111111111111111", age=10.0)
    port = segment(tmp_path, "fastrtps_port7001", age=120.0)  # port names are reused: never touched
    other = tmp_path / "lttng-ust-wait-6"
    other.write_bytes(b"")
    with open(alive[1], "ab") as owner:
        fcntl.flock(owner, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a live participant holds
        assert remove_orphaned_segments(tmp_path, min_age=60.0, now=NOW) == 2
    assert not any(path.exists() for path in (*dead, *dead_shared))
    assert all(path.exists() for path in (*alive, *young, *port, other))


def test_a_missing_directory_removes_nothing(tmp_path):
    assert remove_orphaned_segments(tmp_path / "absent", now=NOW) == 0
