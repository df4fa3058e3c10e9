"""One run per run folder: an exclusive lock on ``RUN_DIR/.lock`` while a run writes there.

Conventions: the lock is an ``fcntl.flock`` on ``RUN_DIR/.lock``, taken without waiting; the
file holds the holder as JSON (``pid``, ``host``, ``started``, ISO 8601 UTC). A second run
that finds the folder locked fails at once (:class:`RunLockedError`) naming the holder. The
lock is released, and the file removed, when the run ends, however it ends short of
``SIGKILL``; the kernel drops the lock of a killed process, so the file it leaves is *stale*:
the next run takes the lock over and names the dead holder in a warning. On a filesystem
without ``flock`` (some network mounts) the run goes on with a warning that it is unlocked.

Which function to use: ``with RunLock.acquire(folder):`` (what ``geoloc train`` does, on rank 0).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import warnings
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType

__all__ = ["LOCK_NAME", "RunLock", "RunLockedError"]

LOCK_NAME = ".lock"
_UNSUPPORTED = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class RunLockedError(ValueError):
    """The run folder is locked by another running process (named in the message)."""


def _describe(text: str) -> str:
    """The holder recorded in a lock file, in words."""
    try:
        info = json.loads(text)
        return f"pid {info['pid']} on {info['host']}, started {info['started']}"
    except (ValueError, KeyError, TypeError):
        return "a process that has not written its name yet"


def _read(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    return os.read(fd, 4096).decode("utf-8", errors="replace").strip()


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.fstat(fd).st_ino == os.stat(path).st_ino
    except FileNotFoundError:
        return False


class RunLock:
    """The lock of one run folder, held by this process until :meth:`release`."""

    def __init__(self, folder: Path, fd: int | None) -> None:
        self.folder = folder
        self.path = folder / LOCK_NAME
        self._fd = fd

    @classmethod
    def acquire(cls, folder: str | os.PathLike) -> RunLock:
        """Lock ``folder`` (an existing folder) for this process, or raise :class:`RunLockedError`."""
        folder = Path(folder)
        path = folder / LOCK_NAME
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _describe(_read(fd))
                os.close(fd)
                raise RunLockedError(
                    f"run folder {folder} is in use by another geoloc run ({holder}); wait for "
                    f"it to end, or train into another --out (lock file: {path})"
                ) from None
            except OSError as err:
                os.close(fd)
                if err.errno not in _UNSUPPORTED:
                    raise
                warnings.warn(
                    f"run folder {folder}: its filesystem cannot lock files ({err.strerror}); "
                    "make sure no other run writes into it",
                    stacklevel=2,
                )
                return cls(folder, None)
            # The holder before us may have removed the file between our open and our lock:
            # then we hold a lock on a file nobody else will see, and must take the new one.
            if _same_file(fd, path):
                break
            os.close(fd)
        previous = _read(fd)
        if previous:
            warnings.warn(
                f"run folder {folder}: took over the stale lock of {_describe(previous)}: that "
                "process is no longer running (it was killed or its machine stopped)",
                stacklevel=2,
            )
        record = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
        os.fsync(fd)
        return cls(folder, fd)

    def release(self) -> None:
        """Remove the lock file, then unlock (so a waiting opener sees the file is gone)."""
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RunLock:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
