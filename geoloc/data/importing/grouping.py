"""Frames of a capture grouped into sequences, and sequences into train / test / val splits.

Conventions:

- A frame is named by its source path relative to the images folder (COLMAP) or the JSON's
  folder (``transforms.json``), with ``/`` separators: ``seq1/000123.jpg``. Its *number* is
  the last run of digits in the file name's stem (``123``), its *prefix* what comes before
  that run without trailing ``_ - .`` or spaces (``frame_000123`` has prefix ``frame``).
- Grouping (``group``): ``"folder"`` puts the frames of each sub-folder in one sequence named
  by the folder (``"."`` for the top folder); ``"prefix"`` also splits a folder by prefix
  (``seq1_0001.png`` and ``seq2_0001.png`` give ``seq1`` and ``seq2``; in a sub-folder,
  ``dir/seq1``); ``"none"`` makes one sequence, ``"all"``. Within a sequence frames are in
  natural order of their names (``frame2`` before ``frame10``). With ``max_gap`` a sequence is
  cut wherever the frame number jumps by more than ``max_gap``; the pieces are named
  ``NAME#1``, ``NAME#2``, ...
- Splits by sequence: the sequences named in ``test`` (and ``val``) go there, all others to
  train. A name is a sequence's full name (``images/seq3``) or, where exactly one sequence
  ends with it after a ``/``, its short name (``seq3``); a name that is no sequence, or that
  fits several, is an error listing them.
- Splits by blocks (``"blocks"``, for a single capture): each sequence is cut into contiguous
  blocks of ``block_size`` frames (a shorter remainder joins its sequence's last block);
  blocks are numbered across all sequences, and block ``i`` is a test block when
  ``floor((i + 1) f) > floor(i f)`` for the test fraction ``f``: for ``f = 0.2``, every fifth
  block (the 5th, 10th, ...), so that most test frames are far from any training frame.
  Consecutive blocks of the same split form one sequence; clips never cross a sequence
  boundary, so no clip mixes training and test frames.
- A resulting sequence with fewer than ``min_frames`` frames cannot hold a clip: it is left
  out and listed (:attr:`Splits.short`), never dropped silently.

Which function to use: :func:`group_frames`, then :func:`split_by_sequence` or
:func:`split_by_blocks`.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Literal

__all__ = [
    "CaptureFrame",
    "Grouping",
    "OutputSequence",
    "SourceSequence",
    "Splits",
    "group_frames",
    "split_by_blocks",
    "split_by_sequence",
]

Grouping = Literal["folder", "prefix", "none"]
SplitName = Literal["train", "test", "val"]

_DIGITS = re.compile(r"(\d+)")
_LAST_NUMBER = re.compile(r"(\d+)(?!.*\d)")


@dataclass(frozen=True)
class CaptureFrame:
    """One posed image of a capture.

    ``name`` is its source name (see the module rules), ``image`` the file, ``index`` its row
    in the capture's pose tensor, ``camera`` the key of its intrinsics, ``size`` the
    ``(width, height)`` the source says it has (None when it does not say), and ``source`` /
    ``where`` the file and place (``"line 12"``, ``"frames[3]"``) that list it.
    """

    name: str
    image: Path
    index: int
    camera: str
    size: tuple[int, int] | None
    source: Path
    where: str


@dataclass(frozen=True)
class SourceSequence:
    """The frames of one group, in order."""

    name: str
    frames: list[CaptureFrame]


@dataclass(frozen=True)
class OutputSequence:
    """A sequence of the imported scene: its split, what it came from, its frames in order.

    ``source`` is the group name, plus ``[first:end]`` frame positions within the group for a
    block split (``seq1[0:200]``).
    """

    split: SplitName
    source: str
    frames: list[CaptureFrame]


@dataclass(frozen=True)
class Splits:
    """The sequences of each split in order, and the ones too short to keep."""

    sequences: list[OutputSequence]
    short: list[OutputSequence] = field(default_factory=list)


def frame_number(name: str) -> int | None:
    """The last run of digits in the stem of ``name``, or None."""
    m = _LAST_NUMBER.search(PurePosixPath(name).stem)
    return int(m.group(1)) if m else None


def _prefix(name: str) -> str:
    stem = PurePosixPath(name).stem
    m = _LAST_NUMBER.search(stem)
    return (stem[: m.start()] if m else stem).rstrip("_-. ")


def _natural_key(name: str) -> list[tuple[int, int | str]]:
    return [(0, int(p)) if p.isdigit() else (1, p) for p in _DIGITS.split(name) if p]


def _group_name(name: str, group: Grouping) -> str:
    if group == "none":
        return "all"
    folder = str(PurePosixPath(name).parent)
    if group == "folder":
        return folder
    if group == "prefix":
        prefix = _prefix(name)
        if not prefix:
            return folder
        return prefix if folder == "." else f"{folder}/{prefix}"
    raise ValueError(f"group: expected 'folder', 'prefix' or 'none', got {group!r}")


def group_frames(
    frames: Sequence[CaptureFrame], group: Grouping = "folder", max_gap: int | None = None
) -> list[SourceSequence]:
    """The frames grouped into sequences (in natural order of their names), see the module rules."""
    if max_gap is not None and max_gap < 1:
        raise ValueError(f"--max-gap: must be at least 1, got {max_gap}")
    groups: dict[str, list[CaptureFrame]] = {}
    for f in frames:
        groups.setdefault(_group_name(f.name, group), []).append(f)
    out = []
    for name in sorted(groups, key=_natural_key):
        members = sorted(groups[name], key=lambda f: _natural_key(f.name))
        if max_gap is None:
            out.append(SourceSequence(name, members))
            continue
        pieces: list[list[CaptureFrame]] = [[]]
        last: int | None = None
        for f in members:
            number = frame_number(f.name)
            if number is None:
                raise ValueError(
                    f"{f.source}: {f.where}: --max-gap: image {f.name} has no frame number in "
                    "its name"
                )
            if last is not None and number - last > max_gap:
                pieces.append([])
            pieces[-1].append(f)
            last = number
        if len(pieces) == 1:
            out.append(SourceSequence(name, pieces[0]))
        else:
            out += [SourceSequence(f"{name}#{k}", p) for k, p in enumerate(pieces, start=1)]
    return out


def _keep_long(sequences: list[OutputSequence], min_frames: int) -> Splits:
    return Splits(
        [s for s in sequences if len(s.frames) >= min_frames],
        [s for s in sequences if len(s.frames) < min_frames],
    )


def _full_name(wanted: str, names: list[str], option: str) -> str:
    """The sequence ``wanted`` names: itself, or the only sequence ending in ``/wanted``."""
    if wanted in names:
        return wanted
    fits = [n for n in names if n.endswith("/" + wanted)]
    if len(fits) == 1:
        return fits[0]
    if fits:
        raise ValueError(
            f"{option}: {wanted!r} fits {len(fits)} sequences: {', '.join(fits)}; give the full name"
        )
    raise ValueError(
        f"{option}: no sequence {wanted!r}; the capture's sequences are: {', '.join(names)}"
    )


def split_by_sequence(
    sequences: list[SourceSequence],
    test: Sequence[str],
    val: Sequence[str] = (),
    *,
    min_frames: int = 1,
) -> Splits:
    """Named sequences to test (and val), the others to train."""
    names = [s.name for s in sequences]
    test = [_full_name(w, names, "--test-seqs") for w in test]
    val = [_full_name(w, names, "--val-seqs") for w in val]
    both = set(test) & set(val)
    if both:
        raise ValueError(f"--val-seqs: {sorted(both)} are test sequences too")
    out = []
    for s in sequences:
        split: SplitName = "test" if s.name in test else "val" if s.name in val else "train"
        out.append(OutputSequence(split, s.name, s.frames))
    return _keep_long(out, min_frames)


def split_by_blocks(
    sequences: list[SourceSequence],
    test_fraction: float,
    block_size: int,
    *,
    min_frames: int = 1,
) -> Splits:
    """Contiguous blocks, every ``1 / test_fraction``-th to test (see the module rules)."""
    if not 0 < test_fraction < 1:
        raise ValueError(f"--test-fraction: must be in (0, 1), got {test_fraction}")
    if block_size < 1:
        raise ValueError(f"--block-size: must be at least 1, got {block_size}")
    out: list[OutputSequence] = []
    block = 0
    for s in sequences:
        n = len(s.frames)
        starts = list(range(0, max(n - block_size, 0) + 1, block_size)) if n >= block_size else [0]
        bounds = [*starts, n]
        runs: list[tuple[SplitName, int, int]] = []
        for first, end in itertools.pairwise(bounds):
            test = math.floor((block + 1) * test_fraction) > math.floor(block * test_fraction)
            split: SplitName = "test" if test else "train"
            block += 1
            if runs and runs[-1][0] == split:
                runs[-1] = (split, runs[-1][1], end)
            else:
                runs.append((split, first, end))
        out += [OutputSequence(sp, f"{s.name}[{a}:{b}]", s.frames[a:b]) for sp, a, b in runs]
    if not any(s.split == "test" for s in out):
        raise ValueError(
            f"--split blocks: {block} block(s) of {block_size} frames give no test block at "
            f"--test-fraction {test_fraction}; use a smaller --block-size"
        )
    return _keep_long(out, min_frames)
