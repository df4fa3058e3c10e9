"""The one error type of the data layer: :class:`DatasetError` names the file and the problem.

:func:`read_text` reads a dataset's text files (split lists, pose files) as every geoloc text
file is read (:func:`geoloc.io.read_text_utf8`: UTF-8, the byte offset of a bad byte named),
with the problem raised as a :class:`DatasetError`.
"""

from __future__ import annotations

from pathlib import Path

from geoloc.io import FormatError, read_text_utf8

__all__ = ["DatasetError", "read_text", "split_file_lines"]


class DatasetError(ValueError):
    """Bad data on disk: ``str(err)`` is ``"PATH: problem"``; ``err.path`` is the file or folder."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def read_text(path: Path, what: str = "file") -> str:
    """The UTF-8 text of ``path``; :class:`DatasetError` if it cannot be read or decoded."""
    try:
        return read_text_utf8(path)
    except FormatError as err:
        raise DatasetError(err.path, err.problem) from None
    except OSError as err:
        raise DatasetError(path, f"cannot read the {what}: {err.strerror or err}") from None


def split_file_lines(path: Path, entries: str, *, header: int = 0) -> list[tuple[int, str]]:
    """``(line number, stripped line)`` of each non-empty line of a split file after its
    ``header`` lines; :class:`DatasetError` if the file is missing, unreadable, shorter than its
    header or lists no ``entries``."""
    if not path.is_file():
        raise DatasetError(path, "split file is missing")
    lines = read_text(path, "split file").splitlines()
    if len(lines) < header:
        raise DatasetError(path, f"expected {header} header lines, the file has {len(lines)}")
    rows = [(n, line.strip()) for n, line in enumerate(lines[header:], header + 1) if line.strip()]
    if not rows:
        raise DatasetError(path, f"split file lists no {entries}")
    return rows
