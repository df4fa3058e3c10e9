"""Training frames held in memory: every frame decoded and resized once, not at every step.

Decoding a PNG and resizing it (kornia's antialiased resize: a Gaussian blur, then bilinear
interpolation) for every clip of every step costs more CPU than the small networks of a CPU
run spend on the clip. :func:`preload_frames` does that work once per frame, when the run
opens its data, and keeps the result: per sequence one float32 tensor ``(M, 3, h, w)`` in
``[0, 1]``, each frame resized exactly as :func:`geoloc.data.make_transform` resizes it
(:func:`~geoloc.data.transforms.resize_short_side` on ``uint8 / 255``; the resize of a frame
does not depend on the frames batched with it, so the values are bit for bit those of the
per-clip path). A clip's transform then finds frames at its size (its resize is a no-op) and
only normalizes and crops them.

Unlike the frame cache (:mod:`geoloc.data.framecache`, frames rounded to 8 bits on disk by
``geoloc prepare``), nothing is written and nothing is rounded: a run trains on the same
numbers whether its frames were preloaded or decoded clip by clip. The cost is memory:
``4 * 3 * h * w`` bytes a frame (about 65 kB at 64x85, 1 MB at 256x341), so the run's
config bounds it (``data.preload_mib``) and a larger split is decoded clip by clip.

A :class:`FramePool` keeps the decoded frames for later runs of the same process: the demo
trains five methods and evaluates six on one scene, and with one pool each frame is decoded
once instead of at every run. A pool trusts the files it has read: it reuses a sequence's
frames only while every image file has the size and modification time it had when decoded.

Which function to use: :func:`preload_frames` (returns ``None`` when the frames do not fit;
``pool`` to share them between runs); :func:`resized_bytes` for what they would take;
:class:`MemoryFrames` is what a :class:`~geoloc.data.ClipDataset` reads from.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from geoloc.data.errors import DatasetError
from geoloc.data.images import read_image
from geoloc.data.sequence import Sequence
from geoloc.data.transforms import resize_short_side

__all__ = ["FramePool", "MemoryFrames", "preload_frames", "resized_bytes"]

# Frames decoded and resized per batch while loading: bounds the float copy of full-size frames.
_CHUNK = 64


@dataclass(frozen=True)
class MemoryFrames:
    """Resized float32 frames of some sequences: ``read(name, indices)`` -> ``(N, 3, h, w)``."""

    frames: dict[str, torch.Tensor]

    def read(self, name: str, indices: list[int]) -> torch.Tensor:
        """A copy of the frames ``indices`` of sequence ``name`` (the store is never aliased)."""
        return self.frames[name][indices]

    def __contains__(self, name: object) -> bool:
        return name in self.frames

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.frames.values())


def _resized(seq: Sequence, start: int, stop: int, size: int) -> torch.Tensor:
    """Frames ``start:stop`` of ``seq`` decoded and resized, ``(n, 3, h, w)`` float32."""
    images = [read_image(p) for p in seq.image_paths[start:stop]]
    if len({i.shape for i in images}) > 1:
        raise DatasetError(
            seq.source,
            f"sequence {seq.name!r}: images differ in size ({sorted({i.shape for i in images})}); "
            "a sequence's images must share one size",
        )
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2)
    return resize_short_side(x.to(torch.float32) / 255.0, size)


def resized_bytes(sequences: list[Sequence], size: int) -> int:
    """Bytes the resized float32 frames of ``sequences`` take (each sequence's first frame
    decoded to learn its size)."""
    total = 0
    for seq in sequences:
        first = _resized(seq, 0, 1, size)
        total += len(seq) * first[0].numel() * first.element_size()
    return total


def _load(seq: Sequence, size: int) -> torch.Tensor:
    chunks = [_resized(seq, s, s + _CHUNK, size) for s in range(0, len(seq), _CHUNK)]
    if len({tuple(c.shape[1:]) for c in chunks}) > 1:
        raise DatasetError(
            seq.source,
            f"sequence {seq.name!r}: images differ in size; a sequence's images must share one",
        )
    return torch.cat(chunks)


_FileState = tuple[tuple[int, int], ...]


def _file_state(seq: Sequence) -> _FileState:
    """Size and modification time of every image of ``seq``: what a pool checks before reuse."""
    states = []
    for path in seq.image_paths:
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise DatasetError(path, "image file is missing") from None
        states.append((st.st_size, st.st_mtime_ns))
    return tuple(states)


class FramePool:
    """Resized frames kept between runs of one process, per sequence and shorter side.

    A sequence is known by its image paths; its frames are reused only while every file has
    the size and modification time it had when decoded (else they are decoded again). The
    pool holds what it was given until it is dropped: its owner bounds its memory.
    """

    def __init__(self) -> None:
        self._held: dict[tuple[int, tuple[str, ...]], tuple[_FileState, torch.Tensor]] = {}
        self.decoded = 0  # sequences decoded (not reused), for tests and benchmarks

    def _key(self, seq: Sequence, size: int) -> tuple[int, tuple[str, ...]]:
        return size, tuple(str(p) for p in seq.image_paths)

    def held(self, seq: Sequence, size: int) -> torch.Tensor | None:
        """``seq``'s frames at ``size`` if the pool holds them and their files are unchanged."""
        entry = self._held.get(self._key(seq, size))
        if entry is None or entry[0] != _file_state(seq):
            return None
        return entry[1]

    def load(self, seq: Sequence, size: int) -> torch.Tensor:
        """``seq``'s frames at ``size``, decoded now unless held."""
        frames = self.held(seq, size)
        if frames is None:
            state = _file_state(seq)
            frames = _load(seq, size)
            self._held[self._key(seq, size)] = (state, frames)
            self.decoded += 1
        return frames

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for _, t in self._held.values())


def preload_frames(
    sequences: list[Sequence],
    size: int,
    *,
    limit_bytes: int,
    pool: FramePool | None = None,
) -> MemoryFrames | None:
    """The frames of ``sequences`` at shorter side ``size``, or ``None`` when they would take
    more than ``limit_bytes`` (or there are none). With ``pool``, frames it holds are reused
    and those decoded now are kept in it."""
    if not sequences or limit_bytes <= 0:
        return None
    held = {seq.name: pool.held(seq, size) for seq in sequences} if pool is not None else {}
    known = sum(t.numel() * t.element_size() for t in held.values() if t is not None)
    missing = [seq for seq in sequences if held.get(seq.name) is None]
    if known + resized_bytes(missing, size) > limit_bytes:
        return None
    if pool is None:
        return MemoryFrames({seq.name: _load(seq, size) for seq in sequences})
    return MemoryFrames({seq.name: pool.load(seq, size) for seq in sequences})
