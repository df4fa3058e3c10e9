"""Microsoft 7-Scenes on disk.

Layout: ``<root>/<scene>/TrainSplit.txt`` and ``TestSplit.txt`` (and optionally
``ValSplit.txt``, as ``geoloc synth`` writes) with lines ``sequenceN``
(N not zero-padded) naming folders ``seq-NN``; each holds ``frame-XXXXXX.color.png``
(640x480 RGB), ``frame-XXXXXX.depth.png`` (16-bit mm, unused here) and
``frame-XXXXXX.pose.txt``: a 4x4 camera-to-world matrix, rows of tab-separated numbers in
scientific notation (each line ends with a tab). Camera frame x right, y down, z forward, so
the matrix is a geoloc pose as is. Translations are not normalized. ``stamps`` are the
frame numbers ``XXXXXX``.

Frame names: the number is read as an integer, so two files of one kind whose names give the
same number with other zero padding (``frame-000010.color.png`` and
``frame-0000010.color.png``) are an error naming both, and so is an image whose pose file
writes its number with other padding (``frame-000010.color.png`` with ``frame-10.pose.txt``):
which image belongs to which pose would otherwise be a guess.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from geoloc.data.errors import DatasetError, read_text, split_file_lines
from geoloc.data.scene import Scene, Split
from geoloc.data.sequence import Sequence
from geoloc.geometry import ORTHONORMAL_ATOL, matrix_to_pose

__all__ = ["SevenScenes", "read_pose_matrix", "read_split_file"]

_FRAME = re.compile(r"^frame-(\d+)\.(color\.png|pose\.txt)$")
_SPLIT_LINE = re.compile(r"^sequence(\d+)$")
_SPLIT_FILES = {"train": "TrainSplit.txt", "val": "ValSplit.txt", "test": "TestSplit.txt"}


def read_split_file(path: Path) -> list[int]:
    """Sequence numbers from a ``TrainSplit.txt`` / ``TestSplit.txt`` (lines ``sequenceN``)."""
    numbers = []
    for lineno, line in split_file_lines(path, "sequences"):
        m = _SPLIT_LINE.match(line)
        if m is None:
            raise DatasetError(path, f"line {lineno}: expected 'sequenceN', got {line!r}")
        numbers.append(int(m.group(1)))
    return numbers


def read_pose_matrix(path: Path) -> torch.Tensor:
    """The 4x4 float64 matrix of a 7-Scenes ``pose.txt`` (any whitespace, trailing tabs)."""
    text = read_text(path, "pose file")
    rows = [line.split() for line in text.splitlines() if line.strip()]
    if len(rows) != 4 or any(len(r) != 4 for r in rows):
        shape = [len(r) for r in rows]
        raise DatasetError(path, f"expected 4 rows of 4 numbers, got rows of lengths {shape}")
    try:
        return torch.tensor([[float(v) for v in r] for r in rows], dtype=torch.float64)
    except ValueError as err:
        raise DatasetError(path, f"not a number: {err}") from None


class SevenScenes(Scene):
    """``open_scene("7scenes", root, "chess")``; ``orthonormalize=True`` repairs slightly-off rotations."""

    dataset = "7scenes"

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        orthonormalize: bool = False,
        atol: float = ORTHONORMAL_ATOL,
        normalize_translation: bool = False,
        **options,
    ) -> None:
        super().__init__(root, name, normalize_translation=normalize_translation, **options)
        self.scene_dir = self.root / name
        if not self.scene_dir.is_dir():
            raise DatasetError(self.scene_dir, "scene folder does not exist")
        self._orthonormalize = orthonormalize
        self._atol = atol

    def default_cache_dir(self) -> Path:
        return self.scene_dir / ".geoloc_cache"

    def _has_val(self) -> bool:
        return (self.scene_dir / _SPLIT_FILES["val"]).is_file()

    def _read_split(self, split: Split) -> list[Sequence]:
        split_file = self.scene_dir / _SPLIT_FILES[split]
        return [self._read_sequence(f"seq-{n:02d}") for n in read_split_file(split_file)]

    def _split_listing(self, split: Split) -> tuple[list[str], Path] | None:
        split_file = self.scene_dir / _SPLIT_FILES[split]
        if not split_file.is_file():
            return None
        return [f"seq-{n:02d}" for n in read_split_file(split_file)], split_file

    def _read_sequence(self, name: str) -> Sequence:
        folder = self.scene_dir / name
        if not folder.is_dir():
            raise DatasetError(folder, "sequence folder (named in the split file) does not exist")
        images, poses = _frame_files(folder)
        for have, lack, what in ((images, poses, "pose.txt"), (poses, images, "color.png")):
            missing = sorted(set(have) - set(lack))
            if missing:
                example = have[missing[0]]
                raise DatasetError(
                    example,
                    f"has no matching {what} ({len(missing)} such frame(s) in {folder.name})",
                )
        if not images:
            raise DatasetError(folder, "no frame-XXXXXX.color.png images in the sequence folder")
        frames = sorted(images)
        matrices = torch.stack([read_pose_matrix(poses[i]) for i in frames])
        try:
            pose = matrix_to_pose(
                matrices, orthonormalize=self._orthonormalize, atol=self._atol, name="pose"
            )
        except ValueError:
            # Find the offending file, then raise its own message.
            for i, T in zip(frames, matrices, strict=True):
                try:
                    matrix_to_pose(
                        T, orthonormalize=self._orthonormalize, atol=self._atol, name="pose matrix"
                    )
                except ValueError as err:
                    raise DatasetError(poses[i], str(err)) from None
            raise
        return Sequence(
            name=name,
            image_paths=[images[i] for i in frames],
            poses=pose,
            stamps=torch.tensor(frames, dtype=torch.int64),
            source=folder,
            stamp_unit="frame",
        )


def _frame_files(folder: Path) -> tuple[dict[int, Path], dict[int, Path]]:
    """``(images, poses)`` of a sequence folder by frame number; two names for one number, or an
    image and pose whose numbers are padded differently, are an error naming both files."""
    images: dict[int, Path] = {}
    poses: dict[int, Path] = {}
    for entry in sorted(folder.iterdir()):
        m = _FRAME.match(entry.name)
        if m is None:
            continue
        found = images if m.group(2) == "color.png" else poses
        number = int(m.group(1))
        if number in found:
            raise DatasetError(
                folder,
                f"two files for frame {number}: {found[number].name} and {entry.name} (the "
                "same number with other zero padding); remove or rename one",
            )
        found[number] = entry
    for number in sorted(set(images) & set(poses)):
        image, pose = images[number], poses[number]
        if image.name.split(".")[0] != pose.name.split(".")[0]:
            raise DatasetError(
                image,
                f"its pose file is named {pose.name}: frame {number} with other zero padding; "
                "an image and its pose must carry the same frame name",
            )
    return images, poses
