"""What the commands share: the error a command prints without a traceback, argument types."""

from __future__ import annotations

import argparse
from typing import Any, TypeAlias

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


def add_pgo_arguments(p: argparse.ArgumentParser, *, sweep: bool = False) -> None:
    """``--pgo/--no-pgo``, ``--pgo-alpha`` (several values with ``sweep``), ``--pgo-scope``,
    ``--pgo-robust``, ``--pgo-robust-scale``: the config's ``pgo`` section from the command
    line (:func:`pgo_overrides`)."""
    p.add_argument(
        "--pgo",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="test-time PGO (default: on for lsg full, off otherwise)",
    )
    p.add_argument(
        "--pgo-alpha",
        type=float,
        nargs="+" if sweep else None,
        metavar="A",
        help="alpha of eq. (4)" + ("; several values are swept" if sweep else ""),
    )
    p.add_argument(
        "--pgo-scope",
        choices=["clip", "sequence"],
        help="solve eq. (4) per clip (the config's default) or over each whole sequence",
    )
    p.add_argument(
        "--pgo-robust",
        choices=["huber", "cauchy"],
        help="robust kernel on the PGO priors (needs --pgo-robust-scale)",
    )
    p.add_argument(
        "--pgo-robust-scale",
        type=float,
        metavar="K",
        help="the kernel's scale: the weighted prior distance beyond which a prior is "
        "down-weighted (docs/posegraph.md)",
    )


def pgo_overrides(args: argparse.Namespace) -> dict[str, Any] | None:
    """The config overrides the :func:`add_pgo_arguments` options give (``None``: none)."""
    alpha = args.pgo_alpha[0] if isinstance(args.pgo_alpha, list) else args.pgo_alpha
    pgo = {
        key: value
        for key, value in (
            ("alpha", alpha),
            ("scope", args.pgo_scope),
            ("robust", args.pgo_robust),
            ("robust_scale", args.pgo_robust_scale),
        )
        if value is not None
    }
    return {"pgo": pgo} if pgo else None
