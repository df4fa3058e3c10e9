"""An output folder's files, gathered in a hidden folder and moved into place together.

Conventions: a run writes ``OUT``'s files into a *staging* folder, ``OUT/.localize.RANDOM.tmp``
when ``OUT`` exists and ``.OUT.localize.RANDOM.tmp`` beside it when it does not, on the same
filesystem. :meth:`Staging.commit` then renames the staging folder to ``OUT`` (one atomic
rename) or, into an existing ``OUT``, renames each file over its namesake (renames need no
space, so a full disk fails the writes before any file of ``OUT`` changes). A run that fails
or is interrupted removes its staging folder; ``OUT`` is left as it was, or absent.

A staging folder holds a lock (``fcntl.flock`` on its ``.localize.lock``) while its run lives.
The kernel drops the lock of a killed process (``SIGKILL``, a power cut), so the next run into
``OUT`` finds the folder unlocked, removes it and names it in a warning, as the run lock
(:mod:`geoloc.training.runlock`) takes over stale locks; a folder whose run still holds its
lock is left alone.

Which to use: ``with Staging(out) as staging:`` write into ``staging.path``, then
``staging.commit()``.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from types import TracebackType

from geoloc.io import OutputError, fsync_path

__all__ = ["LOCK_NAME", "Staging", "remove_stale"]

LOCK_NAME = ".localize.lock"
_UNSUPPORTED = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}
# a staging folder whose lock file is not there yet is being created: older is a leftover
_CREATING_S = 60.0


def _candidates(out: Path) -> list[Path]:
    found = list(out.parent.glob(f".{out.name}.localize.*.tmp")) if out.parent.is_dir() else []
    if out.is_dir():
        found += list(out.glob(".localize.*.tmp"))
    return sorted(p for p in found if p.is_dir() and not p.is_symlink())


def _is_stale(lock: Path, folder: Path) -> bool:
    """Whether no living process holds ``lock`` (``folder``'s, or a committed one)."""
    try:
        fd = os.open(lock, os.O_RDWR)
    except FileNotFoundError:
        return time.time() - folder.stat().st_mtime > _CREATING_S
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as err:
        if err.errno in _UNSUPPORTED:
            return False  # cannot tell: never delete another run's files
        raise
    finally:
        os.close(fd)
    return True


def remove_stale(out: str | os.PathLike) -> list[Path]:
    """Remove the staging folders (and a committed lock file) that killed runs left for ``out``;
    returns them, each named in a warning."""
    out = Path(out)
    removed = []
    for folder in _candidates(out):
        if _is_stale(folder / LOCK_NAME, folder):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    lock = out / LOCK_NAME
    if lock.is_file() and _is_stale(lock, out):
        lock.unlink(missing_ok=True)
        removed.append(lock)
    for path in removed:
        warnings.warn(
            f"--out {out}: removed what a killed geoloc localize left: {path}", stacklevel=3
        )
    return removed


def _umask() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


class Staging:
    """The staging folder of one run's output folder ``out`` (see the module doc)."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        self.path = self.out  # set by __enter__
        self.committed = False
        self._fd: int | None = None
        self._created: list[Path] = []

    def __enter__(self) -> Staging:
        out = self.out
        for parent in [out, *out.parents]:
            if parent.exists() and not parent.is_dir():
                what = "exists and is not a folder" if parent == out else f"{parent} is a file"
                raise OutputError(f"--out {out}: {what}")
        remove_stale(out)
        if out.is_dir():
            where, name = out, ".localize."
        else:
            where, name = out.parent, f".{out.name}.localize."
        self._created = [p for p in [where, *where.parents] if not p.exists()]
        try:
            where.mkdir(parents=True, exist_ok=True)
            path = Path(tempfile.mkdtemp(prefix=name, suffix=".tmp", dir=where))
            os.chmod(path, 0o777 & ~_umask())
        except OSError as err:
            self._remove_created()
            raise OutputError(f"--out {out}: not writable ({err.strerror or err})") from err
        self.path = path
        fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in _UNSUPPORTED:
                os.close(fd)
                raise
        self._fd = fd
        return self

    def commit(self) -> Path:
        """Move the staged files into ``out`` (see the module doc); returns ``out``."""
        files = [p for p in self.path.iterdir() if p.name != LOCK_NAME]
        try:
            if not self.out.exists():
                os.rename(self.path, self.out)
                self.path = self.out
            else:
                for p in files:
                    os.replace(p, self.out / p.name)
        except OSError as err:
            raise OutputError(f"--out {self.out}: cannot move the results in ({err})") from err
        self.committed = True
        (self.out / LOCK_NAME).unlink(missing_ok=True)
        fsync_path(self.out)
        fsync_path(self.out.parent)
        return self.out

    def _remove_created(self) -> None:
        for folder in self._created:  # deepest first
            try:
                folder.rmdir()
            except OSError:
                break

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)
            self._remove_created()
        elif self.path != self.out:
            shutil.rmtree(self.path, ignore_errors=True)
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
