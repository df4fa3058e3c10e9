"""Reading a text file as geoloc reads every text file it is given: strict UTF-8.

Pose files, split files, sequence lists, configs and TUM trajectories are all read through
:func:`read_text_utf8`, so a file with bytes that are not UTF-8 (a Latin-1 export, a binary
file given by mistake) fails with the file, the line and the byte offset instead of Python's
``'utf-8' codec can't decode ...``. A UTF-8 byte-order mark is dropped; line endings are kept
as they are (``str.splitlines`` reads ``\\n``, ``\\r\\n`` and ``\\r`` alike).

Which function to use: :func:`read_text_utf8`.
"""

from __future__ import annotations

import codecs
import os
from pathlib import Path

from geoloc.io.errors import FormatError

__all__ = ["read_text_utf8"]


def read_text_utf8(path: str | os.PathLike) -> str:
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
