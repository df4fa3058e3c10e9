"""The one error type of the data layer: :class:`DatasetError` names the file and the problem."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DatasetError"]


class DatasetError(ValueError):
    """Bad data on disk: ``str(err)`` is ``"PATH: problem"``; ``err.path`` is the file or folder."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
