"""The frame cache: every frame of a scene decoded and resized once, read back memory-mapped.

Decoding a 640x480 PNG and resizing it costs milliseconds of CPU per frame, so a loader that
does it for every clip cannot keep a GPU busy. ``geoloc prepare 7scenes|cambridge|tum`` (and
``geoloc prepare robotcar --scene``) runs that work once and stores the result; training then
reads frames as bytes from the page cache.

Layout, in the scene's cache folder (``scene.cache_dir``, ``<scene>/.geoloc_cache`` for
7-Scenes), per shorter side ``size``: ``frames_<size>/<sequence>.npy``, one uint8 array
``(M, H, W, 3)`` (RGB, frame order, every frame of the sequence resized so its shorter side
is ``size`` exactly as :func:`geoloc.data.make_transform` resizes: bilinear, antialiased, on
``[0, 1]`` floats, then rounded to 8 bits), and ``frames_<size>/<sequence>.json``, its index
(``format``, ``version``, ``key``, ``frames``, ``shape``, ``source``).

Keyed, so a stale cache is not served: ``key`` hashes ``size``, this format's version and
each image's path, inode, size, modification time and status-change time (``st_ctime``), and
a sequence is read from the cache only when its index's key is the key of its images now and
the array has one frame per image. The status-change time is set by the kernel on every write,
rename or ``utime`` and cannot be set back by a program, so an image rewritten in place is
seen even when its size and modification time were kept (``cp -p``, ``rsync -t``, ``tar x``,
``touch -r``). The key reads no image content; it can miss a change only where the
filesystem does not keep ``st_ctime`` (some network and FUSE mounts report the modification
time instead) or when the clock is set back to the very nanosecond of the earlier change.
Copying or moving the scene makes its cache stale (new paths, inodes): it is redone. Both files are written
atomically, the index last, so a killed ``prepare`` leaves a sequence cached completely or
not at all; run again, it keeps current sequences and redoes the others (resumable).

Reading: :class:`FrameStore` opens the arrays with ``np.load(mmap_mode="r")`` lazily in each
process (DataLoader workers share the pages); a clip copies only its own frames.
``data.frame_cache`` decides when training uses it (:func:`open_frame_cache`): ``"auto"``
when every sequence asked for is cached and current (a stale or partial cache is a warning,
and the images are decoded), ``"require"`` fails naming the sequence and the command to run,
``"off"`` never.

Which function to use: :func:`prepare_frames` (write), :func:`open_frame_cache` (read),
:func:`cache_status` (what is there).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from geoloc.data.errors import DatasetError
from geoloc.data.images import read_image
from geoloc.data.scene import Scene, Split, image_list_key, image_stat
from geoloc.data.sequence import Sequence
from geoloc.data.transforms import resize_short_side
from geoloc.io import atomic_open, remove_temporaries, write_json

__all__ = [
    "MAX_SIZE",
    "FrameCacheMode",
    "FrameStore",
    "cache_status",
    "check_size",
    "frames_folder",
    "open_frame_cache",
    "prepare_frames",
    "resized_frame",
]

FORMAT = "geoloc-frames"
VERSION = 2  # 2: the key holds each image's inode and status-change time
FrameCacheMode = Literal["auto", "require", "off"]
Status = Literal["current", "missing", "stale"]
# Frames decoded per batch while writing: bounds the memory a long sequence needs.
_CHUNK = 64
MAX_SIZE = 4096
"""The largest shorter side ``geoloc prepare`` resizes frames to (the shipped datasets' cameras
have 480 to 1080 pixels); above it, resizing one frame alone would need gigabytes."""


def check_size(size: int) -> int:
    """``size`` if it is a shorter side in ``1..MAX_SIZE``, else ``ValueError`` saying why."""
    if size < 1:
        raise ValueError(f"--size {size}: must be a positive number of pixels")
    if size > MAX_SIZE:
        raise ValueError(
            f"--size {size}: above the largest shorter side, {MAX_SIZE} pixels, that geoloc "
            "resizes frames to"
        )
    return size


def frames_folder(scene: Scene, size: int) -> Path:
    """Where the frames of ``scene`` at shorter side ``size`` are cached."""
    return scene.cache_dir / f"frames_{size}"


def _key(seq: Sequence, size: int) -> str:
    h = hashlib.sha256(
        image_list_key([seq], f"{FORMAT} v{VERSION} size={size} bilinear-antialias").encode()
    )
    for path in seq.image_paths:
        st = image_stat(path)
        h.update(f"{st.st_ino}\0{st.st_ctime_ns}\0".encode())
    return h.hexdigest()


def resized_frame(path: Path, size: int) -> np.ndarray:
    """The uint8 ``(H, W, 3)`` RGB frame the cache stores for the image at ``path``."""
    x = torch.from_numpy(read_image(path)).permute(2, 0, 1)[None].to(torch.float32) / 255.0
    x = resize_short_side(x, size)[0]
    return (x * 255.0).round_().clamp_(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()


def _files(folder: Path, seq: Sequence) -> tuple[Path, Path]:
    return folder / f"{seq.name}.npy", folder / f"{seq.name}.json"


def _status(folder: Path, seq: Sequence, size: int) -> tuple[Status, str]:
    """``(status, why)`` of one sequence's cache."""
    array, index = _files(folder, seq)
    if not index.is_file() or not array.is_file():
        return "missing", "not prepared"
    try:
        meta = json.loads(index.read_text())
        shape = tuple(np.load(array, mmap_mode="r").shape)
    except (OSError, ValueError) as err:
        return "stale", f"unreadable ({err})"
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        return "stale", f"{index.name} is not a geoloc frame index"
    if meta.get("version") != VERSION:
        return "stale", f"format version {meta.get('version')!r}, expected {VERSION}"
    if meta.get("key") != _key(seq, size):
        return "stale", "the images changed since it was written"
    if len(shape) != 4 or shape[0] != len(seq) or shape[3] != 3 or min(shape[1:3]) != size:
        return "stale", f"array of shape {shape} for {len(seq)} frames at size {size}"
    return "current", ""


def cache_status(scene: Scene, sequences: list[Sequence], size: int) -> dict[str, str]:
    """Per sequence name, ``"current"``, ``"missing"`` or ``"stale"``."""
    folder = frames_folder(scene, size)
    return {s.name: _status(folder, s, size)[0] for s in sequences}


def _write_sequence(folder: Path, seq: Sequence, size: int, workers: int) -> list[int]:
    paths = seq.image_paths
    first = resized_frame(paths[0], size)
    array, index = _files(folder, seq)
    shape = [len(paths), *first.shape]
    header = {"descr": "|u1", "fortran_order": False, "shape": tuple(shape)}
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool, atomic_open(array, "wb") as f:
        np.lib.format.write_array_header_1_0(f, header)
        for start in range(0, len(paths), _CHUNK):
            chunk = paths[start : start + _CHUNK]
            for path, frame in zip(
                chunk, pool.map(lambda p: resized_frame(p, size), chunk), strict=True
            ):
                if frame.shape != first.shape:
                    raise DatasetError(
                        path,
                        f"resized to {frame.shape[1]}x{frame.shape[0]} but {paths[0].name} to "
                        f"{first.shape[1]}x{first.shape[0]}: a sequence's frames must share "
                        "one size to be cached",
                    )
                f.write(np.ascontiguousarray(frame).tobytes())
    write_json(
        index,
        {
            "format": FORMAT,
            "version": VERSION,
            "key": _key(seq, size),
            "frames": len(paths),
            "shape": shape,
            "size": size,
            "source": str(seq.source),
        },
    )
    return shape


def _all_sequences(scene: Scene) -> list[Sequence]:
    """Every sequence of the scene's splits, each once (raw poses: only the images matter)."""
    seen: dict[str, Sequence] = {}
    splits: tuple[Split, ...] = ("train", "val", "test")
    for split in splits:
        if scene.has_split(split):
            for seq in scene.raw_sequences(split):
                seen.setdefault(seq.name, seq)
    return list(seen.values())


def prepare_frames(scene: Scene, *, size: int = 256, workers: int = 2) -> dict[str, Any]:
    """Cache every frame of every split of ``scene`` at shorter side ``size`` (resumable).

    Returns ``{"cache", "size", "frames", "bytes", "sequences": {name: {"state", "frames",
    "shape"}}}``; ``state`` is ``"written"`` (new), ``"redone"`` (was stale) or ``"reused"``.
    """
    check_size(size)
    folder = frames_folder(scene, size)
    folder.mkdir(parents=True, exist_ok=True)
    remove_temporaries(folder)  # of an interrupted run
    report: dict[str, dict[str, Any]] = {}
    for seq in _all_sequences(scene):
        status, _ = _status(folder, seq, size)
        if status == "current":
            shape = list(np.load(_files(folder, seq)[0], mmap_mode="r").shape)
            state = "reused"
        else:
            shape = _write_sequence(folder, seq, size, workers)
            state = "written" if status == "missing" else "redone"
        report[seq.name] = {"state": state, "frames": len(seq), "shape": shape}
    return {
        "cache": str(folder),
        "size": size,
        "frames": sum(r["frames"] for r in report.values()),
        "bytes": sum(int(np.prod(r["shape"])) for r in report.values()),
        "sequences": report,
    }


@dataclass
class FrameStore:
    """Cached frames of some sequences: ``store.read(name, indices)`` -> uint8 ``(N, H, W, 3)``.

    Picklable: the memory maps are opened on first use in each process.
    """

    files: dict[str, Path]
    _arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def read(self, name: str, indices: list[int]) -> np.ndarray:
        array = self._arrays.get(name)
        if array is None:
            array = self._arrays[name] = np.load(self.files[name], mmap_mode="r")
        return np.ascontiguousarray(array[indices])

    def __contains__(self, name: object) -> bool:
        return name in self.files

    def __getstate__(self) -> dict[str, Any]:
        return {"files": self.files, "_arrays": {}}


def _prepare_command(scene: Scene, size: int) -> str:
    return f"geoloc prepare {scene.dataset} --root {scene.root} --scene {scene.name} --size {size}"


def open_frame_cache(
    scene: Scene, sequences: list[Sequence], size: int, mode: FrameCacheMode = "auto"
) -> FrameStore | None:
    """The cached frames of ``sequences``, or ``None`` to decode the images (see module doc)."""
    if mode not in ("auto", "require", "off"):
        raise ValueError(f"frame_cache: expected 'auto', 'require' or 'off', got {mode!r}")
    if mode == "off" or not sequences:
        return None
    folder = frames_folder(scene, size)
    if mode == "auto" and not folder.is_dir():
        return None  # never prepared: nothing to say
    states = {s.name: _status(folder, s, size) for s in sequences}
    bad = {name: st for name, st in states.items() if st[0] != "current"}
    if not bad:
        return FrameStore({s.name: _files(folder, s)[0] for s in sequences})
    name, (status, why) = next(iter(bad.items()))
    message = (
        f"frame cache of sequence {name!r} at size {size} is {status} ({why}); "
        f"{len(bad)} of {len(states)} sequence(s) not current; run '{_prepare_command(scene, size)}'"
    )
    if mode == "require":
        raise DatasetError(folder, message)
    warnings.warn(f"{folder}: {message}; decoding the images instead", stacklevel=2)
    return None
