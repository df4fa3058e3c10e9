"""What the commands share: the error a command prints without a traceback, argument types."""

from __future__ import annotations

import argparse
from typing import TypeAlias

# argparse's own name for what add_subparsers returns; each command adds its parser to it.
Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


class UsageError(Exception):
    """Bad user input found by a library entry point; printed without a traceback."""


def size_argument(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` as ``(width, height)``."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT such as 160x120, got {text!r}"
        ) from None
    return width, height
