"""The run folder: what a training run writes, and the checks made before it writes anything.

``RUN_DIR/`` holds ``config.yaml`` (the resolved config), ``run.json`` (dataset, root, scene,
git revision, command line, number of processes), ``last.pt`` and ``best.pt`` (checkpoints, see
:mod:`geoloc.engine.checkpoint`), ``train_log.csv`` and ``val_log.csv`` (one row per logged
step / validation) and, when the ``tensorboard`` package is importable, TensorBoard event files
under ``tensorboard/``. Every file is written atomically (:mod:`geoloc.io.atomic`); the CSV logs
are appended to row by row between such rewrites.

Which function to use: :func:`prepare_run_dir` (fails early and clearly on an unusable folder),
:func:`git_revision`, :class:`ScalarLog`.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from geoloc.io import atomic_open

__all__ = ["ScalarLog", "git_revision", "prepare_run_dir"]


class RunDirError(ValueError):
    """The run folder cannot be used (not a folder, not writable, already holds a run)."""


def prepare_run_dir(path: str | os.PathLike, *, resume: bool) -> Path:
    """Create ``path`` if needed and prove it writable; refuse to mix runs.

    Without ``resume`` the folder must not hold a checkpoint already; with it, it must.
    """
    path = Path(path)
    for parent in [path, *path.parents]:
        if parent.exists() and not parent.is_dir():
            raise RunDirError(f"run folder {path}: {parent} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        raise RunDirError(f"run folder {path}: not writable ({err.strerror or err})") from err
    last = path / "last.pt"
    if resume and not last.is_file():
        raise RunDirError(
            f"run folder {path}: --resume given but there is no {last.name} to resume"
        )
    if not resume and last.exists():
        raise RunDirError(
            f"run folder {path} already holds a run ({last.name}); pass --resume to continue it "
            "or choose another --out"
        )
    return path


def git_revision() -> str:
    """``git describe --always --dirty`` of the geoloc source tree, or ``"unknown"``."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out + ("-dirty" if dirty else "")


def _step_of(row: dict[str, str]) -> float:
    """A row's step; a row cut short by a kill counts as after every checkpoint."""
    try:
        return int(row["step"]) if all(v is not None for v in row.values()) else math.inf
    except (TypeError, ValueError):
        return math.inf


class ScalarLog:
    """Rows of scalars to a CSV file, plus TensorBoard when it is installed.

    ``truncate_after(step)`` drops rows a killed run wrote after its last checkpoint, so a
    resumed run's log has each step once.
    """

    def __init__(self, path: Path, tensorboard_dir: Path | None = None) -> None:
        self.path = path
        self._fields: list[str] | None = None
        self._writer: Any = None
        if tensorboard_dir is not None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional; the CSV has the same numbers
                pass
            else:
                self._writer = SummaryWriter(str(tensorboard_dir))

    def truncate_after(self, step: int) -> None:
        if not self.path.is_file():
            return
        with self.path.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if _step_of(r) <= step]
        if rows:
            self._fields = list(rows[0])
            self._rewrite(rows)
        else:
            self.path.unlink()

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        with atomic_open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self._fields or [])
            w.writeheader()
            w.writerows(rows)

    def log(self, row: dict[str, Any]) -> None:
        if self._fields is None and self.path.is_file():
            with self.path.open(newline="") as f:
                self._fields = next(csv.reader(f), None)
        if self._fields is None or set(row) - set(self._fields):
            old = []
            if self.path.is_file():
                with self.path.open(newline="") as f:
                    old = list(csv.DictReader(f))
            self._fields = [
                *(self._fields or []),
                *(k for k in row if k not in (self._fields or [])),
            ]
            self._rewrite(old)
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self._fields).writerow(row)
        if self._writer is not None:
            for k, v in row.items():
                if k != "step" and isinstance(v, int | float):
                    self._writer.add_scalar(f"{self.path.stem}/{k}", v, int(row["step"]))
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
