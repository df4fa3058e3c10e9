"""``geoloc localize``: frames from a folder, a video or a camera -> a trajectory in a folder.

Offline (default): every frame is read first (a video's decoded frames are held in memory;
use ``--max-frames`` or ``--stream`` for long ones), then localized at once as ``geoloc eval``
does; a frame the video's decoder reports damaged stops it, naming the frame. ``--stream``:
each frame is localized as it arrives (:mod:`geoloc.localize.stream`), in bounded memory,
with a progress line every few seconds; a damaged video frame is a failed frame. Ctrl-C
(``SIGINT``) or ``SIGTERM`` ends a stream and keeps the frames localized so far (the summary's
``interrupted`` names the signal); offline, either stops the run and nothing is written. What
``OUT/`` receives is :mod:`geoloc.localize.trajectory`'s, all of it or nothing: nothing is
written when localizing fails (a video that ends before the frames its container declares, a
stream whose every frame failed, a failed write), and ``OUT`` is left as it was.

Which function to use: :func:`localize_to_folder` (the command calls it).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from geoloc.io import format_stamp
from geoloc.localize.frames import DamagedFrame, FrameSource, open_source
from geoloc.localize.relocalizer import Relocalizer
from geoloc.localize.stamps import Stamp
from geoloc.localize.trajectory import FramePose, TrajectoryWriter

__all__ = ["PROGRESS_EVERY_S", "localize_to_folder"]

PROGRESS_EVERY_S = 2.0
"""Seconds between progress lines of a stream (the first comes after as long)."""


def _progress_line(frames: int, elapsed: float, last: FramePose | None) -> str:
    line = f"{frames} frames, {frames / max(elapsed, 1e-9):.2f} frames/s"
    if last is not None and last.pose is not None:
        x, y, z = last.pose.tensor()[:3].tolist()
        line += f", last pose t = ({x:.3f}, {y:.3f}, {z:.3f}) m"
    return line


class Terminated(KeyboardInterrupt):
    """``SIGTERM`` arrived: handled as Ctrl-C is (a stream keeps what it localized)."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, ``SIGTERM`` raises :class:`Terminated` (main thread only: elsewhere
    Python cannot take signals, and the default stays)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise Terminated("SIGTERM")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _inside(out: Path, folder: Path) -> bool:
    out, folder = out.resolve(), folder.resolve()
    return out == folder or folder in out.parents


def localize_to_folder(
    *,
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    images: str | os.PathLike | None = None,
    video: str | os.PathLike | None = None,
    camera: int | None = None,
    stream: bool = False,
    mode: str = "carried",
    pgo: bool | None = None,
    device: str = "cpu",
    stamps: str | os.PathLike | None = None,
    max_frames: int | None = None,
    scene_map: str | os.PathLike | None = None,
    map_fusion: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Localize one source into ``out``; returns a summary (frames, failed, frames/s, ...).

    ``pgo=None``: offline as ``geoloc eval`` (on for lsg full), in a stream off.
    ``scene_map``: refine every pose against this map (``map_fusion``: and fuse them with the
    network's VO, :meth:`Relocalizer.from_checkpoint`); the summary then gives the map and
    how many frames were refined.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out}: exists and is not a folder")
    if images is not None and _inside(out, Path(images)):
        raise ValueError(
            f"--out {out}: is the --images folder or inside the --images folder {images}: "
            "its files would be taken as frames by the next run; give another --out"
        )
    if camera is not None and not stream and max_frames is None:
        raise ValueError("--camera: give --stream, or --max-frames to localize that many offline")
    if map_fusion and scene_map is None:
        raise ValueError("--map-fusion needs a map (--map MAP)")
    reloc_options: dict[str, Any] = {"device": device, "pgo": False if stream else pgo}
    if scene_map is not None:
        reloc_options.update(map=scene_map, map_fusion=map_fusion)
    with _sigterm_as_interrupt():
        return _localize(
            reloc_options=reloc_options,
            checkpoint=checkpoint,
            out=out,
            source=open_source(
                images=images, video=video, camera=camera, stamps=stamps, max_frames=max_frames
            ),
            stream=stream,
            mode=mode,
            pgo=pgo,
            progress=progress,
        )


def _localize(
    *,
    reloc_options: dict[str, Any],
    checkpoint: str | os.PathLike,
    out: Path,
    source: FrameSource,
    stream: bool,
    mode: str,
    pgo: bool | None,
    progress: Callable[[str], None] | None,
) -> dict[str, Any]:
    reloc = Relocalizer.from_checkpoint(checkpoint, **reloc_options)
    started = time.perf_counter()
    interrupted: str | bool = False
    stamps: list[Stamp] | None = None
    if source.stamps is not None:  # the keys of the source's unit -> stamps as given
        keys = source.stamps.tolist()
        in_seconds = source.stamp_unit == "us"
        stamps = [float(format_stamp(k, "us")) if in_seconds else int(k) for k in keys]
    if not stream:
        items = []
        for _, image in source.frames:
            if isinstance(image, DamagedFrame):
                raise ValueError(f"{image}; offline localization needs every frame")
            items.append(image)
        trajectory = reloc.localize(items, stamps)
        trajectory.write(out)
        count, failed, use_pgo = len(trajectory), 0, reloc.pgo
        refined = sum(bool(f.refined) for f in trajectory.frames)
    else:
        session = reloc.stream(mode=mode, pgo=pgo)
        last_shown = started
        unit = source.stamp_unit
        refined = 0
        how = f"stream, {mode}"
        if reloc.refiner is not None:
            how += ", refined against a map" + (" and fused" if session.map_fusion else "")
        with TrajectoryWriter(out, unit, mode=how) as writer:
            try:
                for i, (label, image) in enumerate(source.frames):
                    stamp = None if stamps is None else stamps[i]
                    name = str(label) if isinstance(label, Path) else label
                    if isinstance(image, DamagedFrame):
                        result = session.fail(str(image), stamp, source=name)
                    else:
                        result = session.push(image, stamp, source=name)
                    writer.add(result)
                    refined += bool(result.refined)
                    now = time.perf_counter()
                    if progress is not None and now - last_shown >= PROGRESS_EVERY_S:
                        progress(_progress_line(writer.count, now - started, result))
                        last_shown = now
            except Terminated:
                interrupted = "SIGTERM"
            except KeyboardInterrupt:
                interrupted = "SIGINT"
        count, failed, use_pgo = writer.count, writer.failed, session.pgo
    seconds = time.perf_counter() - started
    summary: dict[str, Any] = {
        "out": str(out),
        "checkpoint": reloc.source,
        "mode": f"stream ({mode})" if stream else "offline",
        "pgo": use_pgo,
        "frames": count,
        "localized": count - failed,
        "failed": failed,
        "seconds": round(seconds, 3),
        "frames_per_s": round(count / seconds, 3) if seconds > 0 else None,
        "interrupted": interrupted,
    }
    if reloc.refiner is not None:
        summary.update(
            map=reloc.map_source,
            map_fusion=reloc.map_fusion if not stream else session.map_fusion,
            refined=refined,
        )
    return summary
