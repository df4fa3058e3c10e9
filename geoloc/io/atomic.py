"""Atomic writes: a file appears under its name complete, or not at all.

Every write goes to a hidden temporary file in the target's folder, ``.NAME.RANDOM.tmp``,
created exclusively (never another's file; mode ``0o666`` less the umask, as any new file).
When the writing code returns, the file is flushed and fsynced, renamed over the target with
``os.replace`` (atomic within a folder on POSIX), and the folder is fsynced so that the rename
outlives a power cut. On any exception, ``KeyboardInterrupt`` included, the temporary file is
removed and a file already under the name is left as it was. Missing parent folders are
created. Of two processes writing one name, the last rename wins; a reader never sees a
partial file.

Which function to use:

- text, bytes or JSON in memory: :func:`write_text`, :func:`write_bytes`, :func:`write_json`
- a library that writes into an open file: ``with atomic_open(path, "wb") as f:`` then
  ``torch.save(obj, f)``, ``np.savez(f, ...)``, ``torch.export.save(program, f)``,
  ``fig.savefig(f, format="png")``; ``atomic_open(path, "w", newline="")`` for ``csv``
- an OpenCV image: ``write_bytes(path, cv2.imencode(".png", image)[1].tobytes())``
- a whole folder filled file by file (a synthetic scene): ``with atomic_directory(path) as tmp:``
- the temporary files of writers that were killed before they could clean up (``SIGKILL``,
  a power cut), in a folder nobody else writes to: :func:`remove_temporaries`
- an output folder, created and proven writable before the work that fills it starts:
  :func:`ensure_writable_folder`; ``with output_folder(path, what):`` also removes the folders
  it created again when the work fails before writing anything into them
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Literal

from geoloc.io.errors import OutputError

__all__ = [
    "atomic_directory",
    "atomic_open",
    "ensure_writable_folder",
    "fsync_path",
    "output_folder",
    "remove_temporaries",
    "write_bytes",
    "write_json",
    "write_text",
]


def _hidden_sibling(path: Path, kind: str) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.{kind}")


def fsync_path(path: Path) -> None:
    """Flush a file's or a folder's entry to disk (a folder: the names created in it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_open(
    path: str | os.PathLike,
    mode: Literal["w", "wb"] = "w",
    *,
    encoding: str = "utf-8",
    newline: str | None = None,
) -> Iterator[IO[Any]]:
    """Yield an open file (text ``"w"`` or binary ``"wb"``) whose content replaces ``path``."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _hidden_sibling(path, "tmp")
    f: IO[Any]
    if mode == "w":
        f = open(tmp, "x", encoding=encoding, newline=newline)
    else:
        f = open(tmp, "xb")
    try:
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)


def ensure_writable_folder(
    path: str | os.PathLike, what: str, *, error: Callable[[str], Exception] = OutputError
) -> Path:
    """Create the folder ``path`` if needed and prove that a file can be created in it.

    ``error`` (:class:`OutputError` by default) ``"WHAT PATH: problem"`` for a path under a
    regular file, a folder that cannot be created, or one that cannot be written; the probe
    file leaves no trace.
    """
    path = Path(path)
    for parent in [path, *path.parents]:
        if parent.exists() and not parent.is_dir():
            raise error(f"{what} {path}: {parent} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        raise error(f"{what} {path}: not writable ({err.strerror or err})") from err
    return path


@contextmanager
def output_folder(
    path: str | os.PathLike, what: str, *, error: Callable[[str], Exception] = OutputError
) -> Iterator[Path]:
    """:func:`ensure_writable_folder`, then the block; if the block raises, the folders this
    call created are removed again as long as they are empty, so a failure leaves no trace."""
    path = Path(path)
    created = [p for p in [path, *path.parents] if not p.exists()]  # deepest first
    ensure_writable_folder(path, what, error=error)
    try:
        yield path
    except BaseException:
        for folder in created:
            try:
                folder.rmdir()
            except OSError:  # not empty: something was written, which is kept
                break
        raise


def remove_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files (``.NAME.RANDOM.tmp``) left in ``folder``; returns them.

    Only for a folder no other process is writing to: it would delete their files in progress.
    """
    stale = sorted(p for p in Path(folder).glob(".*.tmp") if p.is_file())
    for p in stale:
        p.unlink()
    return stale


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (no newline translation); returns ``path``."""
    with atomic_open(path, "w", encoding=encoding, newline="") as f:
        f.write(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2) -> Path:
    """Write ``obj`` as JSON (indented, keys in their order, a final newline) atomically."""
    return write_text(path, json.dumps(obj, indent=indent) + "\n")


@contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a new hidden folder beside ``path`` to fill; on success it takes ``path``'s place.

    A folder already at ``path`` is moved aside, replaced and then deleted; on any exception
    the new folder is deleted and ``path`` is left as it was. The swap is atomic against a
    failing or interrupted process; the files inside are not fsynced one by one.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _hidden_sibling(path, "tmp")
    tmp.mkdir()
    old = None
    try:
        yield tmp
        if path.exists():
            old = _hidden_sibling(path, "old")
            path.rename(old)
        try:
            tmp.rename(path)
        except BaseException:
            if old is not None:
                old.rename(path)
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old)
    fsync_path(path.parent)
