"""Reading text files whose every problem is a :class:`~geoloc.io.FormatError` naming the file.

Which function to use: :func:`read_text` (the whole file), :func:`numbered_lines` (its lines
with 1-based numbers), :func:`finite_number` (one field that must be a finite number).
"""

from __future__ import annotations

import math
from pathlib import Path

from geoloc.io.errors import FormatError

__all__ = ["finite_number", "numbered_lines", "read_text"]


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path``; ``FormatError`` if it cannot be read or is not UTF-8."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise FormatError(path, f"not UTF-8 text (byte {err.start})") from None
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
