"""A CPU hog for the benchmarks that measure the graph beside load (flake.py, bench_recorder_pause.py)."""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Iterator


def _busy_loop() -> None:
    while True:
        pass


@contextlib.contextmanager
def cpu_hog(processes: int) -> Iterator[None]:
    """``processes`` busy-looping processes (1 takes one core) for the duration of the block."""
    hogs = [multiprocessing.Process(target=_busy_loop, daemon=True) for _ in range(processes)]
    for hog in hogs:
        hog.start()
    try:
        yield
    finally:
        for hog in hogs:
            hog.terminate()
        for hog in hogs:
            hog.join()
