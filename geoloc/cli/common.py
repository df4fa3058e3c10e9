"""What the commands share: the error a command prints without a traceback, argument types,
and one helper per option that several commands take (``--dataset --root --scene``, ``--run``
or ``--checkpoint``, ``--out``, ``--device``, the ``--pgo`` family)."""

from __future__ import annotations

import argparse
from typing import Any, TypeAlias

from geoloc.data.registry import DATASETS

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


def add_root_argument(
    p: argparse.ArgumentParser | argparse._ArgumentGroup, *, required: bool = True
) -> None:
    """``--root``: the dataset's root folder."""
    p.add_argument("--root", required=required, help="dataset root folder")


def add_scene_arguments(
    p: argparse.ArgumentParser | argparse._ArgumentGroup,
    *,
    required: bool = True,
    scene_help: str = "scene name",
) -> None:
    """``--dataset`` (a registered format), ``--root`` and ``--scene``: which scene."""
    p.add_argument("--dataset", required=required, choices=list(DATASETS))
    add_root_argument(p, required=required)
    p.add_argument("--scene", required=required, help=scene_help)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """``--run`` or ``--checkpoint`` (one of the two): the trained model to use."""
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--run", help="run folder (uses best.pt, else last.pt)")
    which.add_argument("--checkpoint", help="checkpoint file")


def add_split_argument(
    p: argparse.ArgumentParser | argparse._ArgumentGroup, default: str, help: str
) -> None:
    """``--split``: which of the scene's splits (``train``, ``val``, ``test``) the command reads."""
    p.add_argument("--split", choices=["train", "val", "test"], default=default, help=help)


def add_out_argument(
    p: argparse.ArgumentParser, help: str = "output folder", default: str | None = None
) -> None:
    """``--out``: where the command writes (required unless it has a ``default``)."""
    p.add_argument("--out", required=default is None, default=default, help=help)


def add_device_argument(p: argparse.ArgumentParser, default: str = "cpu") -> None:
    """``--device``: ``cpu``, ``cuda`` or ``auto`` (CUDA when there is one)."""
    p.add_argument(
        "--device", choices=["cpu", "cuda", "auto"], default=default, help=f"(default: {default})"
    )
