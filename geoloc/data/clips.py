"""Windowing sequences into clips of ``steps`` frames, for training and for evaluation.

A clip is ``steps`` frames of one sequence, ``skip`` frames apart: indices
``s, s + k, ..., s + (steps - 1) k``. Clips never cross a sequence boundary.

Training (``mode="train"``): one clip per start frame, so clips overlap. With a fixed
skip ``k`` the starts are ``0 .. M - 1 - (steps - 1) k``. With ``random_skip=True`` every
start with room for skip 1 is used (``0 .. M - steps``) and each time a clip is read its
skip is drawn uniformly from ``1 .. min(skip, (M - 1 - s) // (steps - 1))``, the largest
skip that still fits (so clips near the end get smaller skips instead of being lost).

Evaluation (``mode="eval"``) covers every frame exactly once. With skip ``k`` a sequence
splits into the ``k`` interleaved subsequences ``r, r + k, r + 2k, ...`` (``r < k``; just the
sequence itself for ``k = 1``). Each is tiled by consecutive non-overlapping clips of
``steps`` frames; if its length is not a multiple of ``steps`` the last clip is shifted back
to end at its last frame, overlapping the one before. A frame takes its prediction from the
*first* clip that contains it (:meth:`ClipDataset.eval_assignment`), so the frames of the
shifted last clip that were already covered keep the earlier clip's prediction. Every clip
therefore has full length (the models and PGO see only ``steps``-frame windows), and the
overlap is at most ``steps - 1`` frames per subsequence.

A sequence too short for one clip is an error (naming it), in either mode: its frames
would otherwise be skipped silently.

Frames are decoded from the image files, or read from the frame cache when ``frames`` (a
:class:`~geoloc.data.framecache.FrameStore`) is given: the same frames, already resized, or
from memory (a :class:`~geoloc.data.memframes.MemoryFrames`: float32 frames in ``[0, 1]``,
decoded and resized once, which the transform then does not resize again).
``as_uint8=True`` returns them untransformed as uint8, for a transform that runs on the
training device over whole batches (:class:`~geoloc.data.transforms.BatchTransform`).

Which function to use: :class:`ClipDataset`; the index arithmetic alone:
:func:`train_starts`, :func:`eval_windows`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from geoloc.data.errors import DatasetError
from geoloc.data.framecache import FrameStore
from geoloc.data.images import read_image
from geoloc.data.memframes import MemoryFrames
from geoloc.data.sequence import Sequence

__all__ = ["ClipDataset", "eval_windows", "train_starts"]

TransformFn = Callable[[torch.Tensor], torch.Tensor]
ClipHook = Callable[
    [torch.Tensor, Sequence, list[int], torch.Tensor], tuple[torch.Tensor, torch.Tensor]
]
"""``(uint8 frames (N, 3, H, W), sequence, frame indices, poses (N, 7)) -> (frames, poses)``."""


def _check_args(steps: int, skip: int) -> None:
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: must be a positive integer, got {steps!r}")
    if not isinstance(skip, int) or skip < 1:
        raise ValueError(f"skip: must be a positive integer, got {skip!r}")


def train_starts(length: int, steps: int, skip: int, random_skip: bool) -> list[int]:
    """Start frames of the training clips of a sequence of ``length`` frames (may be empty)."""
    _check_args(steps, skip)
    span = (steps - 1) * (1 if random_skip else skip) + 1
    return list(range(max(0, length - span + 1)))


def eval_windows(length: int, steps: int, skip: int = 1) -> tuple[list[list[int]], np.ndarray]:
    """``(clips, assignment)`` tiling a sequence (see the module doc).

    ``clips[c]`` lists the frame indices of clip ``c``; ``assignment`` is ``(length, 2)``
    int64, row ``i`` = ``(c, slot)`` with ``clips[c][slot] == i`` the clip that predicts frame
    ``i``. Raises ``ValueError`` when a subsequence has fewer than ``steps`` frames.
    """
    _check_args(steps, skip)
    clips: list[list[int]] = []
    for r in range(skip):
        sub = list(range(r, length, skip))
        if len(sub) < steps:
            raise ValueError(
                f"a clip of {steps} frames with skip {skip} does not fit in {length} frames"
            )
        starts = list(range(0, len(sub) - steps + 1, steps))
        if starts[-1] + steps < len(sub):
            starts.append(len(sub) - steps)
        clips.extend(sub[s : s + steps] for s in starts)
    assignment = np.full((length, 2), -1, dtype=np.int64)
    for c, clip in enumerate(clips):
        for slot, i in enumerate(clip):
            if assignment[i, 0] < 0:
                assignment[i] = (c, slot)
    return clips, assignment


class ClipDataset(Dataset):
    """Clips of ``steps`` frames from ``sequences``; ``ds[k]`` is a dict (see :meth:`__getitem__`).

    ``transform`` maps a clip's ``uint8 (N, 3, H, W)`` images to ``float32 (N, 3, H', W')``
    (see :func:`geoloc.data.make_transform`); without one the images are returned as float32
    in ``[0, 1]`` at their size on disk (or in the cache), or as they are with ``as_uint8``.
    ``frames`` reads every sequence's frames from the frame cache (or from memory) instead of
    its images. ``clip_hook`` changes each clip's frames (uint8, or float32 from memory) and
    poses before the transform (novel views, :mod:`geoloc.data.novelviews`).
    """

    def __init__(
        self,
        sequences: list[Sequence],
        steps: int = 7,
        skip: int = 1,
        random_skip: bool = False,
        transform: TransformFn | None = None,
        mode: Literal["train", "eval"] = "train",
        frames: FrameStore | MemoryFrames | None = None,
        as_uint8: bool = False,
        clip_hook: ClipHook | None = None,
    ) -> None:
        _check_args(steps, skip)
        if as_uint8 and transform is not None:
            raise ValueError("as_uint8: returns the frames untransformed; give no transform")
        if as_uint8 and isinstance(frames, MemoryFrames):
            raise ValueError("as_uint8: frames held in memory are float32, not uint8")
        if mode not in ("train", "eval"):
            raise ValueError(f"mode: expected 'train' or 'eval', got {mode!r}")
        if mode == "eval" and random_skip:
            raise ValueError("random_skip: evaluation clips use a fixed skip")
        if not sequences:
            raise ValueError("sequences: need at least one sequence")
        names = [s.name for s in sequences]
        if len(set(names)) != len(names):
            raise ValueError(f"sequences: names must be unique, got {names}")
        if frames is not None and any(n not in frames for n in names):
            raise ValueError(
                f"frames: the frame cache holds none of {[n for n in names if n not in frames]}"
            )
        self.frames, self.as_uint8 = frames, as_uint8
        self.sequences = list(sequences)
        self.steps, self.skip, self.random_skip = steps, skip, random_skip
        self.transform = transform
        self.clip_hook = clip_hook
        self.mode = mode
        # Plain tensors (not LieTensors) travel to DataLoader workers cheaply.
        self._poses = [s.poses.tensor().to(torch.float64) for s in self.sequences]
        self._clips: list[tuple[int, int]] = []  # train: (sequence, start)
        self._windows: list[tuple[int, list[int]]] = []  # eval: (sequence, frame indices)
        self._assignment: dict[str, torch.Tensor] = {}
        for q, seq in enumerate(self.sequences):
            span = (steps - 1) * (1 if random_skip else skip) + 1
            if mode == "train" and len(seq) < span:
                raise DatasetError(
                    seq.source,
                    f"sequence {seq.name!r} has {len(seq)} frames, too few for a clip of "
                    f"{steps} frames with skip {skip}",
                )
            if mode == "train":
                self._clips.extend((q, s) for s in train_starts(len(seq), steps, skip, random_skip))
            else:
                try:
                    windows, assignment = eval_windows(len(seq), steps, skip)
                except ValueError as err:
                    raise DatasetError(
                        seq.source, f"sequence {seq.name!r} ({len(seq)} frames): {err}"
                    ) from None
                offset = len(self._windows)
                assignment[:, 0] += offset
                self._assignment[seq.name] = torch.from_numpy(assignment)
                self._windows.extend((q, w) for w in windows)

    def __len__(self) -> int:
        return len(self._clips) if self.mode == "train" else len(self._windows)

    def clip_indices(self, k: int) -> tuple[int, list[int]]:
        """``(sequence position, frame indices)`` of clip ``k`` (training skips drawn afresh)."""
        if not 0 <= k < len(self):
            raise IndexError(f"clip index {k} out of range for {len(self)} clips")
        if self.mode == "eval":
            return self._windows[k]
        q, start = self._clips[k]
        skip = self.skip
        if self.random_skip and self.steps > 1:
            fits = (len(self.sequences[q]) - 1 - start) // (self.steps - 1)
            skip = int(torch.randint(1, min(self.skip, fits) + 1, ()).item())
        return q, [start + i * skip for i in range(self.steps)]

    def __getitem__(self, k: int) -> dict[str, object]:
        """``{"images": float32 (N, 3, H, W), "poses": float32 (N, 7) SE3 storage,
        "sequence": str, "indices": int64 (N,), "stamps": int64 (N,), "clip": int}``
        (``images`` uint8 with ``as_uint8``)."""
        q, indices = self.clip_indices(k)
        seq = self.sequences[q]
        images = self._images(seq, indices)
        idx = torch.tensor(indices, dtype=torch.int64)
        poses = self._poses[q][idx].to(torch.float32)
        if self.clip_hook is not None:
            images, poses = self.clip_hook(images, seq, indices, poses)
        if self.transform is not None:
            out = self.transform(images)
        elif self.as_uint8 or images.dtype != torch.uint8:
            out = images
        else:
            out = images.to(torch.float32) / 255.0
        return {
            "images": out,
            "poses": poses,
            "sequence": seq.name,
            "indices": idx,
            "stamps": seq.stamps[idx],
            "clip": k,
        }

    def _images(self, seq: Sequence, indices: list[int]) -> torch.Tensor:
        """``(N, 3, H, W)`` frames: float32 from memory, else uint8 from the cache or decoded."""
        if isinstance(self.frames, MemoryFrames):
            return self.frames.read(seq.name, indices)
        return torch.from_numpy(self._read(seq, indices)).permute(0, 3, 1, 2).contiguous()

    def _read(self, seq: Sequence, indices: list[int]) -> np.ndarray:
        """uint8 ``(N, H, W, 3)`` frames, from the cache or decoded."""
        if isinstance(self.frames, FrameStore):
            return self.frames.read(seq.name, indices)
        frames = [read_image(seq.image_paths[i]) for i in indices]
        shapes = {f.shape for f in frames}
        if len(shapes) > 1:
            raise DatasetError(
                seq.source,
                f"sequence {seq.name!r}: images of one clip differ in size "
                f"({sorted(shapes)}): {[seq.image_paths[i].name for i in indices]}",
            )
        return np.stack(frames)

    def with_windows(self, windows: list[tuple[int, list[int]]]) -> ClipDataset:
        """An evaluation dataset of the same sequences, cache and transform whose clips are
        ``windows`` (``(sequence position, frame indices)`` each); it has no assignment."""
        if self.mode != "eval":
            raise ValueError("with_windows: only for mode='eval'")
        for q, w in windows:
            if not 0 <= q < len(self.sequences) or len(w) != self.steps:
                raise ValueError(f"with_windows: bad window {(q, w)} for this dataset")
        view = copy.copy(self)
        view._windows, view._assignment = list(windows), {}
        return view

    def eval_assignment(self) -> dict[str, torch.Tensor]:
        """For each sequence (in order), an int64 ``(M, 2)`` tensor: row ``i`` is
        ``(clip, slot)``, the dataset index and position in it of frame ``i``'s prediction."""
        if self.mode != "eval":
            raise ValueError("eval_assignment: only for mode='eval'")
        return dict(self._assignment)
