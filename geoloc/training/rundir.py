"""The run folder: what a training run writes, and the checks made before it writes anything.

``RUN_DIR/`` holds ``config.yaml`` (the resolved config), ``run.json`` (dataset, root, scene,
git revision, command line, number of processes), ``last.pt`` and ``best.pt`` (checkpoints, see
:mod:`geoloc.runtime.checkpoint`), ``train_log.csv`` and ``val_log.csv`` (one row per logged
step / validation) and, when the ``tensorboard`` package is importable, TensorBoard event files
under ``tensorboard/``. Every file is written atomically (:mod:`geoloc.io.atomic`); the CSV logs
are appended to row by row between such rewrites. While a run writes there, ``.lock`` names it
(:mod:`geoloc.training.runlock`): a second run into the same folder fails at once.

One run, one id: a run gets a random ``run_id`` when it starts, written into ``run.json``, at the
top of ``config.yaml`` and into every checkpoint, and kept by each ``--resume``. Resuming and
evaluating refuse a folder whose files carry different ids (files of two runs mixed, by hand or
by two runs that wrote at once); files without an id (older versions) are not compared.

Which function to use: ``with open_run_dir(path, resume=...):`` (creates, proves writable,
locks, checks; fails early and clearly on an unusable folder), :func:`check_run_identity`,
:func:`git_revision`, :class:`ScalarLog`.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from geoloc.io import atomic_open, output_folder
from geoloc.runtime.trained import RunDirError, check_run_identity
from geoloc.training.runlock import RunLock

__all__ = ["RunDirError", "ScalarLog", "check_run_identity", "git_revision", "open_run_dir"]


@contextmanager
def open_run_dir(path: str | os.PathLike, *, resume: bool) -> Iterator[Path]:
    """The run folder for the block: created if needed, proven writable, locked, and checked.

    Without ``resume`` the folder must not hold a checkpoint already; with it, it must, and its
    disk must have room for one more. The lock is released when the block ends; a folder
    created here is removed again if the block fails before writing into it.
    """
    with (
        output_folder(path, "run folder", error=RunDirError) as folder,
        RunLock.acquire(folder),
    ):
        last = folder / "last.pt"
        if resume and not last.is_file():
            raise RunDirError(
                f"run folder {folder}: --resume given but there is no {last.name} to resume"
            )
        if not resume and last.exists():
            raise RunDirError(
                f"run folder {folder} already holds a run ({last.name}); pass --resume to "
                "continue it or choose another --out"
            )
        if resume:
            _check_room_for(last)
        yield folder


def _check_room_for(checkpoint: Path) -> None:
    """``RunDirError`` unless the disk has room for another file the size of ``checkpoint``
    (a new checkpoint is written in full beside the old one before it replaces it), counting
    the temporary files a killed run left, which the resumed run removes."""
    need = checkpoint.stat().st_size
    left = sum(p.stat().st_size for p in checkpoint.parent.glob(".*.tmp") if p.is_file())
    free = shutil.disk_usage(checkpoint.parent).free + left
    if free < need:
        raise RunDirError(
            f"run folder {checkpoint.parent}: its disk has {free} bytes free, but writing a "
            f"checkpoint needs about {need} (the size of {checkpoint.name}); free some space "
            "first"
        )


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
        """Append ``row`` (rewriting the file when it brings new columns); ``RunDirError`` if the
        file cannot be written (a full disk)."""
        try:
            self._log(row)
        except OSError as err:
            raise RunDirError(f"{self.path}: cannot write the log ({err.strerror or err})") from err

    def _log(self, row: dict[str, Any]) -> None:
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
