"""The ``geoloc`` command: argument parsing only; each subcommand calls one library entry point.

Each subcommand is a pair: ``_add_NAME(subparsers)`` declares its arguments and sets
``func`` to ``_run_NAME(args) -> int``, which imports its layer lazily (so ``geoloc --help``
stays fast) and calls one library function.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

import geoloc


class UsageError(Exception):
    """Bad user input found by a library entry point; printed without a traceback."""


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geoloc",
        description="Camera relocalization from image sequences (Local Supports Global, ICCV 2019).",
    )
    parser.add_argument("--version", action="version", version=f"geoloc {geoloc.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def main(argv: Sequence[str] | None = None) -> int:
    parser = _build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, FileNotFoundError, NotADirectoryError) as err:
        print(f"geoloc {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"geoloc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
