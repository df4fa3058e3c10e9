"""Names that come from data files, and the output files built from them.

A sequence name read from a split file (a TUM ``test.txt`` line, a Cambridge ``seqN`` folder,
a RobotCar date) becomes a folder name when the data is read and a file name when results are
written (``predictions/NAME.txt``). It must therefore be a *plain* name: not empty, not ``.``
or ``..``, without a path separator (``/`` or ``\\``) or a NUL byte. :func:`plain_name` checks
it. Every output file is then built with :func:`output_path`, which also checks that the
resolved file lies inside the output folder (a symbolic link pointing elsewhere is refused too).

Which function to use: :func:`plain_name` (data readers), :func:`output_path` (writers of a
results folder).
"""

from __future__ import annotations

import os
from pathlib import Path

from geoloc.io.errors import OutputError

__all__ = ["output_path", "plain_name"]


def plain_name(name: str) -> str:
    """``name`` unchanged if it is a plain file or folder name; ``ValueError`` saying why not."""
    if name in ("", ".", ".."):
        raise ValueError(f"{name!r} is not a plain name")
    if "/" in name or "\\" in name:
        raise ValueError(f"{name!r} holds a path separator; a plain name is needed")
    if "\0" in name:
        raise ValueError(f"{name!r} holds a NUL byte")
    return name


def output_path(out: str | os.PathLike, *parts: str) -> Path:
    """``out / parts...``, each part a plain name, refused (:class:`OutputError`) unless it
    resolves inside ``out``. Two different part lists are therefore two different files."""
    out = Path(out)
    path = out.joinpath(*parts)
    for part in parts:
        try:
            plain_name(part)
        except ValueError as err:
            raise OutputError(
                f"{path}: {err}, so it could land outside the output folder {out}"
            ) from None
    inside = out.resolve()
    resolved = path.resolve()
    if resolved == inside or not resolved.is_relative_to(inside):
        raise OutputError(f"{path}: would be written outside the output folder {out}")
    return path
