"""Where frames come from: an image folder, a video file or a camera, and their stamps.

Conventions:

- An image folder's frames are its image files (``.png``, ``.jpg``, ``.jpeg``, ``.bmp``,
  ``.tif``, ``.tiff``, ``.webp``; not hidden, not in subfolders) in natural order: names
  compare piecewise, runs of digits as numbers, so ``frame-9`` comes before ``frame-10``.
  Names containing ``.depth.`` are never frames; when some names contain ``.color.``, only
  those are (a 7-Scenes sequence folder, with its ``frame-XXXXXX.depth.png`` and
  ``frame-XXXXXX.pose.txt`` files beside the colour images).
- Stamps (int64 keys, as :mod:`geoloc.io.tum` writes them): from a stamps file when one is
  given (:func:`read_stamps_file`); else the frame number of each file name, its last run of
  digits, when every name has one and they increase along the frames (``frame-000012.color.png``
  is 12, the stamp ``geoloc eval`` gives that 7-Scenes frame); else the frame's index 0, 1, ...
- A stamps file has lines ``stamp name`` (TUM's ``rgb.txt`` style; ``#`` comments and blank
  lines skipped): ``name``, the rest of the line (spaces included), is an image's file name
  (or a path ending in it), or for a video the frame number 0, 1, ... Every frame is listed
  once, stamps increase along the frames (compared as written). Stamps that are all whole
  numbers stay frame numbers (``stamp_unit="frame"``); otherwise they are seconds, kept as
  microseconds (``"us"``), and two that meet at the microsecond are refused.
- A dangling link among an image folder's files is kept as a frame (it fails, by name).
- Videos and cameras are read through OpenCV (``cv2.VideoCapture``); frames come out as RGB
  ``uint8 (H, W, 3)`` arrays (OpenCV decodes BGR; it is swapped here). A video frame the
  decoder reports damaged is a :class:`DamagedFrame`; a video that ends before the frame
  count its container declares raises ``DatasetError`` saying how many frames were read.

Which function to use: :func:`list_images`, :func:`stamps_from_names`, :func:`read_stamps_file`,
:func:`video_frames` / :func:`camera_frames` (iterators of ``(index, image)``); :func:`open_source`
gathers a command's ``--images`` / ``--video`` / ``--camera`` into a :class:`FrameSource`.
"""

from __future__ import annotations

import itertools
import os
import re
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np
import torch

from geoloc.data.errors import DatasetError
from geoloc.io import FormatError, StampUnit, format_stamp, parse_stamp

__all__ = [
    "IMAGE_SUFFIXES",
    "DamagedFrame",
    "FrameSource",
    "camera_frames",
    "frame_number",
    "list_images",
    "natural_key",
    "open_source",
    "read_stamps_file",
    "stamps_from_names",
    "video_frames",
]

_T = TypeVar("_T")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key comparing runs of digits as numbers: ``frame-9`` < ``frame-10``."""
    return tuple(
        (0, int(part)) if part.isdigit() else (1, part)
        for part in _DIGITS.split(name)
        if part != ""
    )


def frame_number(name: str) -> int | None:
    """The last run of digits in a file name (``frame-000012.color.png`` -> 12), or None."""
    runs = _DIGITS.findall(name)
    return int(runs[-1]) if runs else None


def list_images(folder: str | os.PathLike) -> list[Path]:
    """The frames of an image folder in natural order (see the module doc)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(
            folder, "no such image folder" if not folder.exists() else "not a folder"
        )
    # a dangling link is kept: it fails as a frame, by name, rather than vanish from the clip
    files = [
        p
        for p in folder.iterdir()
        if (p.is_file() or (p.is_symlink() and not p.exists())) and not p.name.startswith(".")
    ]
    images = [
        p for p in files if p.suffix.lower() in IMAGE_SUFFIXES and ".depth." not in p.name.lower()
    ]
    colour = [p for p in images if ".color." in p.name.lower()]
    images = colour or images
    if not images:
        kinds = sorted({p.suffix.lower() or "(no suffix)" for p in files})
        held = f"it holds {len(files)} other files ({', '.join(kinds)})" if files else "it is empty"
        raise DatasetError(
            folder, f"no image files ({', '.join(IMAGE_SUFFIXES)}) in the folder; {held}"
        )
    return sorted(images, key=lambda p: natural_key(p.name))


def stamps_from_names(names: list[str]) -> tuple[torch.Tensor, StampUnit]:
    """Frame numbers of ``names`` when each has one and they increase, else indices."""
    numbers = [frame_number(n) for n in names]
    known = [n for n in numbers if n is not None]
    if len(known) == len(numbers) and all(a < b for a, b in itertools.pairwise(known)):
        return torch.tensor(known, dtype=torch.int64), "frame"
    return torch.arange(len(names), dtype=torch.int64), "frame"


def _stamp_lines(path: Path) -> list[tuple[str, str, int]]:
    """``(stamp, name, line number)`` of each entry of a stamps file."""
    if not path.is_file():
        raise FileNotFoundError(f"--stamps {path}: no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise FormatError(path, f"not UTF-8 text (byte {err.start})") from None
    entries = []
    for n, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].strip().split(None, 1)
        if not fields:
            continue
        if len(fields) != 2:
            raise FormatError(path, "expected 'stamp name', got a stamp alone", n)
        fields[1] = fields[1].strip()
        try:
            parse_stamp(fields[0], "us")
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
        entries.append((fields[0], fields[1], n))
    if not entries:
        raise FormatError(path, "no stamps")
    return entries


def read_stamps_file(
    path: str | os.PathLike, names: list[str] | None = None, first: int | None = None
) -> tuple[torch.Tensor, StampUnit]:
    """The stamp of each of ``names`` (image file names), or with ``names=None`` of video
    frames ``0, 1, ...``, as many as the file lists; ``first``: only the first ``first`` frames
    (``--max-frames``), which alone need a stamp.

    A name in the file is the rest of its line after the stamp (spaces included) and counts by
    its last part (TUM's ``rgb/1305031102.175304.png`` names ``1305031102.175304.png``).
    ``FormatError`` naming the file and line when a line is malformed, a frame is listed twice
    or not at all, a name is not a frame, or the stamps do not increase along the frames.
    """
    path = Path(path)
    entries = _stamp_lines(path)
    if names is None:
        names = [str(i) for i in range(len(entries))]
    wanted = len(names) if first is None else min(first, len(names))
    position = {n: i for i, n in enumerate(names)}
    listed: dict[int, tuple[str, int]] = {}  # frame position -> (stamp text, line)
    for stamp, name, n in entries:
        i = position.get(Path(name).name)
        if i is None:
            raise FormatError(path, f"{name!r} is not one of the {len(names)} frames", n)
        if i in listed:
            raise FormatError(path, f"{name!r} is listed twice (also on line {listed[i][1]})", n)
        listed[i] = (stamp, n)
    missing = [names[i] for i in range(wanted) if i not in listed]
    if missing:
        raise FormatError(
            path,
            f"{len(missing)} of the {wanted} frames have no stamp (the first: {missing[0]!r})",
        )
    texts = [listed[i][0] for i in range(wanted)]
    unit: StampUnit = "frame" if all(re.fullmatch(r"[+-]?\d+", t) for t in texts) else "us"
    keys = [parse_stamp(t, unit) for t in texts]
    for i in range(1, len(keys)):
        if Decimal(texts[i]) <= Decimal(texts[i - 1]):
            raise FormatError(
                path,
                f"stamps must increase along the frames: {names[i - 1]!r} has {texts[i - 1]}, "
                f"the next frame {names[i]!r} has {texts[i]}",
                listed[i][1],
            )
        if keys[i] <= keys[i - 1]:
            raise FormatError(
                path,
                f"{texts[i - 1]} and {texts[i]} (frames {names[i - 1]!r} and {names[i]!r}) are "
                f"the same microsecond, {format_stamp(keys[i], unit)} s: geoloc keeps stamps "
                "in seconds to the microsecond",
                listed[i][1],
            )
    return torch.tensor(keys, dtype=torch.int64), unit


@dataclass(frozen=True)
class DamagedFrame:
    """A frame the decoder reported as damaged (or could not give): ``reason`` says how; it is
    localized as a failed frame."""

    reason: str

    def __str__(self) -> str:
        return self.reason


class _DecoderLog:
    """What FFmpeg prints on the standard error (file descriptor 2) during one call.

    OpenCV gives no other sign of a damaged frame: its FFmpeg backend returns the frame with the
    damage concealed and logs the error. The descriptor is borrowed only for the call; other
    lines written meanwhile are passed back to the standard error.
    """

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile()

    def call(self, fn: Callable[[], _T]) -> tuple[_T, str | None]:
        """``fn()`` and the first FFmpeg message it logged (its ``[codec @ 0x...]`` cut)."""
        sys.stderr.flush()
        saved = os.dup(2)
        self._file.seek(0)
        self._file.truncate()
        os.dup2(self._file.fileno(), 2)
        try:
            result = fn()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        self._file.seek(0)
        lines = self._file.read().decode("utf-8", errors="replace").splitlines()
        decoder = [x for x in lines if _FFMPEG_LINE.match(x)]
        other = [x for x in lines if not _FFMPEG_LINE.match(x)]
        if other:
            print("\n".join(other), file=sys.stderr)
        message = _FFMPEG_LINE.sub("", decoder[0]).strip() if decoder else None
        return result, message

    def close(self) -> None:
        self._file.close()


# "[ffv1 @ 0x55d0c3a1e700] slice CRC mismatch": FFmpeg's log lines
_FFMPEG_LINE = re.compile(r"^\[[\w:,-]+ @ 0x[0-9a-f]+\] ?")


def _capture_frames(
    capture: cv2.VideoCapture, max_frames: int | None, video: Path | None = None
) -> Iterator[tuple[int, np.ndarray | DamagedFrame]]:
    """The capture's frames; for a ``video`` file, frames the decoder reported damaged as
    :class:`DamagedFrame`, and ``DatasetError`` when it ends before the frames its container
    declares."""
    declared = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if video is not None else 0
    log = _DecoderLog() if video is not None else None
    try:
        i = 0
        while max_frames is None or i < max_frames:
            if log is not None:
                (ok, bgr), problem = log.call(capture.read)
            else:
                (ok, bgr), problem = capture.read(), None
            if not ok:
                if video is not None and declared > 0 and i < declared:
                    why = (
                        f"the decoder reported: {problem}" if problem else "no frame could be read"
                    )
                    raise DatasetError(
                        video,
                        f"the video ended after {i} of the {declared} frames its container "
                        f"declares ({why}): the file is truncated or damaged. --max-frames {i} "
                        f"localizes the frames before the end",
                    )
                return
            if problem is not None:
                yield i, DamagedFrame(f"{video}: frame {i} is damaged (the decoder: {problem})")
            elif bgr is None or bgr.size == 0:
                yield i, DamagedFrame(f"frame {i}: the capture gave an empty image")
            else:
                yield i, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            i += 1
    finally:
        capture.release()
        if log is not None:
            log.close()


def video_frames(
    path: str | os.PathLike, max_frames: int | None = None
) -> Iterator[tuple[int, np.ndarray | DamagedFrame]]:
    """``(index, RGB uint8 (H, W, 3))`` for each frame of a video file, opened now.

    A frame the decoder reports damaged comes as a :class:`DamagedFrame`; a video that ends
    before the frames its container declares raises ``DatasetError`` saying how many were read.
    Decoding runs on one thread, so that each decoder message belongs to the frame it is about.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--video {path}: no such file")
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_N_THREADS, 1])
    if not capture.isOpened():
        capture = cv2.VideoCapture(str(path))  # another backend
    if not capture.isOpened():
        raise DatasetError(path, "cannot open the video (not a video, or no decoder for it)")
    return _capture_frames(capture, max_frames, path)


def camera_frames(
    index: int, max_frames: int | None = None
) -> Iterator[tuple[int, np.ndarray | DamagedFrame]]:
    """``(index, RGB uint8 (H, W, 3))`` for each frame of camera ``index``, opened now."""
    if index < 0:
        raise ValueError(f"--camera {index}: a camera index is 0 or more")
    capture = cv2.VideoCapture(index)
    if not capture.isOpened():
        capture.release()
        raise ValueError(f"--camera {index}: cannot open the camera (no camera at this index?)")
    return _capture_frames(capture, max_frames)


def _exactly(
    frames: Iterator[tuple[int, np.ndarray | DamagedFrame]], count: int, stamps: Path, video: Path
) -> Iterator[tuple[Path | int, Path | np.ndarray | DamagedFrame]]:
    """``frames``, checked to be ``count`` frames long (the frames a stamps file lists)."""
    seen = 0
    for i, image in frames:
        if i >= count:
            raise FormatError(stamps, f"lists {count} frames, {video} has more")
        seen += 1
        yield i, image
    if seen < count:
        raise FormatError(stamps, f"lists {count} frames, {video} has {seen}")


@dataclass
class FrameSource:
    """Frames to localize, as ``(source, image)`` pairs: an image file's path twice (the
    relocalizer decodes it), or a video or camera frame's index and its RGB array (or a
    :class:`DamagedFrame`).

    ``stamps`` (int64, one per frame) is None when the stamps are the frames' indices.
    """

    kind: str
    frames: Iterator[tuple[Path | int, Path | np.ndarray | DamagedFrame]]
    stamps: torch.Tensor | None
    stamp_unit: StampUnit


def open_source(
    *,
    images: str | os.PathLike | None = None,
    video: str | os.PathLike | None = None,
    camera: int | None = None,
    stamps: str | os.PathLike | None = None,
    max_frames: int | None = None,
) -> FrameSource:
    """One of ``images`` (folder), ``video`` (file) or ``camera`` (index), opened and checked;
    ``stamps`` a stamps file (not for a camera); ``max_frames`` the first frames only."""
    if sum(v is not None for v in (images, video, camera)) != 1:
        raise ValueError("give exactly one of --images, --video, --camera")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"--max-frames: must be at least 1, got {max_frames}")
    if images is not None:
        paths = list_images(images)
        names = [p.name for p in paths]
        if stamps:
            keys, unit = read_stamps_file(stamps, names, first=max_frames)
        else:
            keys, unit = stamps_from_names(names[:max_frames])
        paths = paths[:max_frames]
        return FrameSource("images", ((p, p) for p in paths), keys, unit)
    if camera is not None:
        if stamps is not None:
            raise ValueError("--stamps: a live camera's frames are stamped by their index")
        return FrameSource("camera", camera_frames(camera, max_frames), None, "frame")
    assert video is not None
    if stamps is None:
        return FrameSource("video", video_frames(video, max_frames), None, "frame")
    keys, unit = read_stamps_file(stamps)
    if max_frames is not None:
        keys = keys[:max_frames]
    frames = _exactly(video_frames(video, max_frames), len(keys), Path(stamps), Path(video))
    return FrameSource("video", frames, keys, unit)
