"""``geoloc localize``: frames from a folder, a video or a camera -> a trajectory in a folder.

Offline (default): every frame is read first (a video's decoded frames are held in memory;
use ``--max-frames`` or ``--stream`` for long ones), then localized at once as ``geoloc eval``
does. ``--stream``: each frame is localized as it arrives (:mod:`geoloc.localize.stream`), in
bounded memory, with a progress line every few seconds; Ctrl-C ends a stream and keeps the
frames localized so far. What ``OUT/`` receives is :mod:`geoloc.localize.trajectory`'s; nothing
is written when localizing fails.

Which function to use: :func:`localize_to_folder` (the command calls it).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from geoloc.localize.frames import open_source
from geoloc.localize.relocalizer import Relocalizer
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
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Localize one source into ``out``; returns a summary (frames, failed, frames/s, ...).

    ``pgo=None``: offline as ``geoloc eval`` (on for lsg full), in a stream off.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out}: exists and is not a folder")
    if camera is not None and not stream and max_frames is None:
        raise ValueError("--camera: give --stream, or --max-frames to localize that many offline")
    source = open_source(
        images=images, video=video, camera=camera, stamps=stamps, max_frames=max_frames
    )
    reloc = Relocalizer.from_checkpoint(checkpoint, device=device, pgo=False if stream else pgo)
    started = time.perf_counter()
    interrupted = False
    if not stream:
        items = [image for _, image in source.frames]
        trajectory = reloc.localize(items, source.stamps, stamp_unit=source.stamp_unit)
        trajectory.write(out)
        count, failed, use_pgo = len(trajectory), 0, reloc.pgo
    else:
        session = reloc.stream(mode=mode, pgo=pgo)
        last_shown = started
        with TrajectoryWriter(out, source.stamp_unit, mode=f"stream, {mode}") as writer:
            try:
                for i, (label, image) in enumerate(source.frames):
                    stamp = None if source.stamps is None else int(source.stamps[i])
                    name = str(label) if isinstance(label, Path) else label
                    result = session.push(image, stamp, source=name)
                    writer.add(result)
                    now = time.perf_counter()
                    if progress is not None and now - last_shown >= PROGRESS_EVERY_S:
                        progress(_progress_line(writer.count, now - started, result))
                        last_shown = now
            except KeyboardInterrupt:
                interrupted = True
        count, failed, use_pgo = writer.count, writer.failed, session.pgo
    seconds = time.perf_counter() - started
    return {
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
