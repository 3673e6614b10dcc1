"""The ``selftrig`` command: one entry point, one module per subcommand.

Each module in :data:`SUBCOMMANDS` exposes ``register(subparsers)``, which adds its parser and
sets ``func`` (a callable taking the parsed namespace and returning an exit code). Modules are
imported lazily so that ``selftrig decide`` does not pay for matplotlib or rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# One OpenBLAS thread unless the user asks for more, set before numpy loads (it reads the variable
# once). Its worker threads busy-wait between BLAS calls: two `selftrig train` runs side by side
# each kept a second thread at 30-47% of a core (top) and ran at 7.4 s per step; with one thread
# each, 3.0-3.7 s. Torch is limited separately (core.models.limit_torch_threads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from selftrig_ros.core.errors import SelftrigError  # noqa: E402

# subcommand name -> module under selftrig_ros.cli (one line per subcommand).
SUBCOMMANDS: dict[str, str] = {
    "echo": "echo",
    "topics": "topics",
    "record": "record",
    "report": "report",
    "evaluate": "evaluate",
    "graph": "graph",
    "train": "train",
    "decide": "decide",
    "figures": "figures",
    "pareto": "pareto",
    "finetune": "finetune",
    "demo": "demo",
    "optimum": "optimum",
    "bank": "bank",
    "far-field": "far_field",
}


class UsageError(Exception):
    """A command line argparse refused (unknown option, missing or malformed value); the message
    is argparse's, prefixed with the (sub)command."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose refusals are exceptions: :func:`main` prints them as the one
    error line every user error of ``selftrig`` gets (exit 2), without argparse's usage block
    (``--help`` shows it). Subparsers are of this class too (argparse's default)."""

    def error(self, message: str):
        raise UsageError(f"{self.prog}: error: {message}")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="selftrig", description="Optimal self-triggered feedback tools.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name, module in SUBCOMMANDS.items():
        if only is not None and name != only:
            # Register a stub so that `selftrig --help` lists every command without importing all.
            subparsers.add_parser(name, help=f"see `selftrig {name} --help`")
            continue
        importlib.import_module(f"selftrig_ros.cli.{module}").register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only=command if command in SUBCOMMANDS else None)
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (SelftrigError, ValueError, TypeError, OSError) as exc:
        if os.environ.get("SELFTRIG_DEBUG"):
            raise
        # One line, no traceback: bad arguments and unreadable files are user errors.
        print(f"selftrig {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
