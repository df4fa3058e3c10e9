"""Reading text files as geoloc reads every text file it is given: strict UTF-8.

Pose files, split files, sequence lists, configs, TUM trajectories and the import formats are
all read through this module, so a file with bytes that are not UTF-8 (a Latin-1 export, a
binary file given by mistake) fails with the file, the line and the byte offset instead of
Python's ``'utf-8' codec can't decode ...``. A UTF-8 byte-order mark is dropped; line endings
are kept as they are (``str.splitlines`` reads ``\\n``, ``\\r\\n`` and ``\\r`` alike).

Which function to use: :func:`read_text_utf8` (the text; a missing or unreadable file is the
``OSError`` it is), :func:`read_text` (the same, with every problem a
:class:`~geoloc.io.FormatError` naming the file), :func:`numbered_lines` (the lines with
1-based numbers), :func:`finite_number` (one field that must be a finite number).
"""

from __future__ import annotations

import codecs
import math
import os
from pathlib import Path

from geoloc.io.errors import FormatError

__all__ = ["finite_number", "numbered_lines", "read_text", "read_text_utf8"]


def read_text_utf8(path: str | os.PathLike[str]) -> str:
    """The text of ``path``; :class:`FormatError` naming the line and byte offset if it is not
    UTF-8. ``OSError`` (a missing or unreadable file) propagates unchanged."""
    path = Path(path)
    data = path.read_bytes()
    start = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[start:].decode("utf-8")
    except UnicodeDecodeError as err:
        offset = start + err.start
        line = data.count(b"\n", 0, offset) + 1
        raise FormatError(
            path, f"not UTF-8 text: byte 0x{data[offset]:02x} at byte offset {offset}", line
        ) from None


def read_text(path: Path) -> str:
    """:func:`read_text_utf8`, with a missing or unreadable file a ``FormatError`` too."""
    try:
        return read_text_utf8(path)
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except OSError as err:
        raise FormatError(path, f"cannot read: {err.strerror or err}") from None


def numbered_lines(path: Path) -> list[tuple[int, str]]:
    """``(line number, text)`` of every line of ``path``, blank and comment lines included."""
    return list(enumerate(read_text(path).splitlines(), start=1))


def finite_number(text: str, what: str) -> float:
    """``float(text)``; ``ValueError`` naming ``what`` if it is not a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{what} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{what} {text!r} is not finite")
    return value
