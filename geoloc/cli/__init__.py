"""The ``geoloc`` command: argument parsing only; each subcommand calls one library entry point.

One module per subcommand (``geoloc.cli.synth``, ``inspect``, ``prepare``, ``train``,
``evaluate`` for ``eval``, ``localize``, ``demo``, ``import_scene`` for ``import``,
``score``, ``reproduce``, ``map``, ``refine``), each with ``add(subparsers)``, which declares its
arguments and sets ``func`` to ``run(args) -> int``, which imports its layer lazily (so
``geoloc --help`` stays fast) and calls one library function. The choices of ``--dataset``,
``--model`` and ``--variant`` are the registries' names: :data:`geoloc.data.DATASETS`, the
config's ``MODEL_NAMES`` (those of :data:`geoloc.models.MODELS`, without importing the
networks) and :data:`geoloc.runtime.variants.VARIANTS`.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from geoloc._version import __version__
from geoloc.cli import (
    demo,
    evaluate,
    import_scene,
    inspect,
    localize,
    map,
    prepare,
    refine,
    reproduce,
    score,
    synth,
    train,
)
from geoloc.cli.common import UsageError

__all__ = ["UsageError", "build_parser", "main"]

COMMANDS = (
    synth,
    inspect,
    prepare,
    train,
    evaluate,
    localize,
    demo,
    import_scene,
    score,
    reproduce,
    map,
    refine,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``geoloc`` parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="geoloc",
        description="Camera relocalization from image sequences (Local Supports Global, ICCV 2019).",
    )
    parser.add_argument("--version", action="version", version=f"geoloc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        command.add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``geoloc ARGS``; the exit status (1 for bad input, with a one-line message).

    Warnings are printed as one line each, ``geoloc COMMAND: warning: ...``.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = warnings.formatwarning
    warnings.formatwarning = lambda message, *_, **__: (
        f"geoloc {args.command}: warning: {message}\n"
    )
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, FileNotFoundError, NotADirectoryError) as err:
        print(f"geoloc {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"geoloc {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.formatwarning = previous
