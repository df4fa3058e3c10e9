"""TUM-format posed sequences (a user's own video) on disk.

Layout: ``<root>/<scene>/train.txt`` and ``test.txt`` list sequence folder names, one per
line (plain names: no ``..``, no absolute path, no ``/``; a name in both lists is refused);
each ``<root>/<scene>/<sequence>/`` holds ``poses.txt`` and the images, named by
their timestamp (``<timestamp>.png`` or ``.jpg``; ``image_dir="rgb"`` reads them from a
subfolder instead). ``poses.txt`` lines are ``timestamp tx ty tz qx qy qz qw``: seconds,
the camera-to-world translation and a unit quaternion in x-y-z-w order (TUM's and
geoloc's), read by :func:`geoloc.io.read_tum` under its rules (``#`` comments, duplicates
rejected). Images and poses are matched by exact timestamp: both are read as decimal seconds
and kept as integer microseconds (``stamps``) by the same rule
(:func:`geoloc.io.parse_stamp`), so ``"1305031102.175304"`` in a file name matches
``1305031102.175304`` in ``poses.txt``.
"""

from __future__ import annotations

from pathlib import Path

import pypose as pp
import torch

from geoloc.data.errors import DatasetError, split_file_lines
from geoloc.data.scene import Scene, Split
from geoloc.data.sequence import Sequence
from geoloc.io import FormatError, format_stamp, parse_stamp, plain_name, read_tum

__all__ = ["TumScene", "read_tum_poses"]

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


def read_tum_poses(path: Path) -> tuple[torch.Tensor, pp.LieTensor]:
    """``(stamps int64 microseconds (M,), poses SE3 float64 (M,))`` of a TUM pose file, in file
    order; ``DatasetError`` naming the file (and line) if it is missing or breaks the rules."""
    if not path.is_file():
        raise DatasetError(path, "pose file is missing")
    try:
        return read_tum(path, stamp_unit="us")
    except FormatError as err:
        raise DatasetError(err.path, err.problem) from None


def read_sequence_list(path: Path) -> list[str]:
    """Sequence folder names, one per line, from ``train.txt`` / ``test.txt``; each must be a
    plain name (:func:`geoloc.io.plain_name`)."""
    names = []
    for lineno, name in split_file_lines(path, "sequences"):
        try:
            names.append(plain_name(name))
        except ValueError as err:
            raise DatasetError(path, f"line {lineno}: sequence name {err}") from None
    return names


class TumScene(Scene):
    """``open_scene("tum", root, "office")``: TUM-format sequences with a train/test list."""

    dataset = "tum"

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        image_dir: str = ".",
        normalize_translation: bool = True,
        **options,
    ) -> None:
        super().__init__(root, name, normalize_translation=normalize_translation, **options)
        self.scene_dir = self.root / name
        if not self.scene_dir.is_dir():
            raise DatasetError(self.scene_dir, "scene folder does not exist")
        self.image_dir = image_dir

    def default_cache_dir(self) -> Path:
        return self.scene_dir / ".geoloc_cache"

    def _read_split(self, split: Split) -> list[Sequence]:
        names = read_sequence_list(self.scene_dir / f"{split}.txt")
        return [self._read_sequence(n) for n in names]

    def _split_listing(self, split: Split) -> tuple[list[str], Path] | None:
        path = self.scene_dir / f"{split}.txt"
        return (read_sequence_list(path), path) if split != "val" and path.is_file() else None

    def _read_sequence(self, name: str) -> Sequence:
        folder = self.scene_dir / name
        if not folder.is_dir():
            raise DatasetError(folder, "sequence folder (named in the split file) does not exist")
        image_folder = folder / self.image_dir
        if not image_folder.is_dir():
            raise DatasetError(image_folder, "image folder does not exist")
        pose_file = folder / "poses.txt"
        stamps, poses = read_tum_poses(pose_file)
        images: dict[int, Path] = {}
        for entry in image_folder.iterdir():
            if entry.suffix.lower() not in _IMAGE_SUFFIXES:
                continue
            try:
                stamp = parse_stamp(entry.stem, "us")
            except ValueError as err:
                raise DatasetError(entry, f"image name is not a timestamp: {err}") from None
            if stamp in images:
                raise DatasetError(entry, f"duplicate timestamp: same time as {images[stamp].name}")
            images[stamp] = entry
        posed = set(stamps.tolist())
        unposed = sorted(set(images) - posed)
        if unposed:
            raise DatasetError(
                images[unposed[0]],
                f"image without a pose in {pose_file.name} ({len(unposed)} such image(s))",
            )
        missing = [s for s in stamps.tolist() if s not in images]
        if missing:
            raise DatasetError(
                pose_file,
                f"pose without an image: no image for timestamp {format_stamp(missing[0], 'us')} "
                f"({len(missing)} such pose(s))",
            )
        order = torch.argsort(stamps)
        stamps, poses = stamps[order], pp.SE3(poses.tensor()[order])
        return Sequence(name, [images[s] for s in stamps.tolist()], poses, stamps, pose_file, "us")
