"""The one error type of the data layer: :class:`DatasetError` names the file and the problem.

:func:`read_text` reads a dataset's text files (split lists, pose files) as every geoloc text
file is read (:func:`geoloc.io.read_text_utf8`: UTF-8, the byte offset of a bad byte named),
with the problem raised as a :class:`DatasetError`.
"""

from __future__ import annotations

from pathlib import Path

from geoloc.io import FormatError, read_text_utf8

__all__ = ["DatasetError", "read_text"]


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
