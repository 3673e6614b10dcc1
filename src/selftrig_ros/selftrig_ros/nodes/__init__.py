"""The rclpy nodes: thin adapters over selftrig_ros.core.

Importing this package caps numpy's OpenBLAS at one thread (unless OPENBLAS_NUM_THREADS is set):
five node processes share the cores and their batches are small, so BLAS worker threads only
compete with the other nodes (docs/design.md 1.4). It has to happen before numpy is loaded, which the
node executables guarantee by importing this package first.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
