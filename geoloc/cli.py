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


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="validate a dataset scene and print a JSON summary")
    p.add_argument("--dataset", required=True, choices=["7scenes", "cambridge", "robotcar", "tum"])
    p.add_argument("--root", required=True, help="dataset root folder")
    p.add_argument("--scene", required=True, help="scene name (RobotCar: loop, full, full1..full8)")
    p.add_argument("--steps", type=int, default=7, help="clip length that must fit (default 7)")
    p.set_defaults(func=_run_inspect)


def _run_inspect(args: argparse.Namespace) -> int:
    import json

    from geoloc.data import inspect_scene

    print(json.dumps(inspect_scene(args.dataset, args.root, args.scene, steps=args.steps)))
    return 0


def _add_prepare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("prepare", help="preprocess a dataset (demosaic, resize, ground truth)")
    p.add_argument("dataset", choices=["robotcar"])
    p.add_argument("--root", required=True, help="folder holding the traverse (date) folders")
    p.add_argument(
        "--date",
        action="extend",
        nargs="+",
        default=None,
        help="traverse(s) to prepare, e.g. 2014-06-26-08-53-56 (default: every one under --root)",
    )
    p.add_argument("--size", type=int, default=256, help="shorter image side after resizing")
    p.add_argument("--workers", type=int, default=2, help="threads demosaicing in parallel")
    p.set_defaults(func=_run_prepare)


def _run_prepare(args: argparse.Namespace) -> int:
    import json

    from geoloc.data import prepare_robotcar

    report = prepare_robotcar(args.root, args.date, size=args.size, workers=args.workers)
    print(json.dumps(report))
    return 0


_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_inspect, _add_prepare]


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
