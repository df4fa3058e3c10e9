"""The errors of the I/O layer: :class:`FormatError` (a file that breaks its format, naming the
file and line) and :class:`OutputError` (an output path that cannot or may not be written)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["FormatError", "OutputError"]


class FormatError(ValueError):
    """A file that breaks its format: ``str(err)`` is ``"PATH: line N: problem"``.

    ``err.path`` is the file, ``err.line`` the 1-based line number (``None`` when the problem
    is the file as a whole) and ``err.problem`` the message after ``"PATH: "``.
    """

    def __init__(self, path: str | os.PathLike, problem: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.problem = problem if line is None else f"line {line}: {problem}"
        super().__init__(f"{self.path}: {self.problem}")


class OutputError(ValueError):
    """An output folder or file that cannot be written, or a path outside its output folder;
    ``str(err)`` names the path and the problem."""
