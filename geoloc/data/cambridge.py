"""Cambridge Landmarks on disk.

Layout: ``<root>/<scene>/dataset_train.txt`` and ``dataset_test.txt``: three header lines,
then one line per image ``seqN/frameXXXXX.png X Y Z W P Q R`` with the image path relative
to the scene folder, the camera centre ``C = (X, Y, Z)`` and a quaternion in w-first order
``(W, P, Q, R) = (qw, qx, qy, qz)``. The files come from a VisualSFM (NVM) reconstruction,
whose quaternion is the rotation ``R`` of the projection ``K [R | -R C]``: world-to-camera.
The camera-to-world pose is therefore rotation ``R^T`` and translation ``C``
(``quaternion="world_to_camera"``, the default). ``quaternion="camera_to_world"`` reads the
quaternion as the camera's orientation itself, for data that proves to be written that way.
Sequences are the ``seqN`` folders; ``stamps`` are the frame numbers ``XXXXX``.

Each line's image path is exactly ``FOLDER/IMAGE``, two plain names (no ``..``, no absolute
path), so every image lies inside the scene; its quaternion must have unit norm within
:data:`geoloc.io.NORM_TOLERANCE` (it is then normalized), as in every pose file geoloc reads.
A sequence whose images appear in both lists is refused (:mod:`geoloc.data.scene`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

import torch

from geoloc.data.errors import DatasetError, split_file_lines
from geoloc.data.scene import Scene, Split
from geoloc.data.sequence import Sequence
from geoloc.geometry import pose_from_translation_quaternion
from geoloc.geometry.quaternion import quaternion_conjugate, quaternion_wxyz_to_xyzw
from geoloc.io import plain_name
from geoloc.io.tum import check_quaternion_norm

__all__ = ["Cambridge", "read_cambridge_list"]

QuaternionReading = Literal["world_to_camera", "camera_to_world"]
_HEADER_LINES = 3
_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}
_FRAME_NUMBER = re.compile(r"(\d+)")


def read_cambridge_list(path: Path) -> list[tuple[str, torch.Tensor]]:
    """``(relative image path, [X, Y, Z, W, P, Q, R] float64)`` per line of a dataset list."""
    rows = []
    for lineno, line in split_file_lines(path, "images", header=_HEADER_LINES):
        parts = line.split()
        if len(parts) != 8:
            raise DatasetError(
                path, f"line {lineno}: expected 'IMAGE X Y Z W P Q R', got {len(parts)} fields"
            )
        try:
            values = torch.tensor([float(v) for v in parts[1:]], dtype=torch.float64)
        except ValueError as err:
            raise DatasetError(path, f"line {lineno}: not a number: {err}") from None
        if not bool(torch.isfinite(values).all()):
            raise DatasetError(path, f"line {lineno} ({parts[0]}): pose has NaN or infinite values")
        if float(torch.linalg.vector_norm(values[3:])) < 1e-8:
            raise DatasetError(path, f"line {lineno} ({parts[0]}): quaternion has zero norm")
        try:
            check_quaternion_norm(values[3:].tolist())
        except ValueError as err:
            raise DatasetError(path, f"line {lineno} ({parts[0]}): {err}") from None
        _check_image_path(path, lineno, parts[0])
        rows.append((parts[0], values))
    return rows


class Cambridge(Scene):
    """``open_scene("cambridge", root, "KingsCollege", quaternion="world_to_camera")``."""

    dataset = "cambridge"

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        quaternion: QuaternionReading = "world_to_camera",
        normalize_translation: bool = True,
        **options,
    ) -> None:
        if quaternion not in ("world_to_camera", "camera_to_world"):
            raise ValueError(
                f"quaternion: expected 'world_to_camera' or 'camera_to_world', got {quaternion!r}"
            )
        super().__init__(root, name, normalize_translation=normalize_translation, **options)
        self.scene_dir = self.root / name
        if not self.scene_dir.is_dir():
            raise DatasetError(self.scene_dir, "scene folder does not exist")
        self.quaternion = quaternion
        self._lists: dict[str, list[tuple[str, torch.Tensor]]] = {}

    def default_cache_dir(self) -> Path:
        return self.scene_dir / ".geoloc_cache"

    def _list(self, split: str) -> list[tuple[str, torch.Tensor]]:
        """The parsed ``dataset_<split>.txt``, read once."""
        if split not in self._lists:
            self._lists[split] = read_cambridge_list(self.scene_dir / f"dataset_{split}.txt")
        return self._lists[split]

    def _split_listing(self, split: Split) -> tuple[list[str], Path] | None:
        list_file = self.scene_dir / f"dataset_{split}.txt"
        if split == "val" or not list_file.is_file():
            return None
        return list(dict.fromkeys(Path(rel).parts[0] for rel, _ in self._list(split))), list_file

    def _read_split(self, split: Split) -> list[Sequence]:
        list_file = self.scene_dir / f"dataset_{split}.txt"
        groups: dict[str, list[tuple[int, Path, torch.Tensor]]] = {}
        for rel, values in self._list(split):
            image = self.scene_dir / rel
            parts = Path(rel).parts
            numbers = _FRAME_NUMBER.findall(Path(rel).stem)
            if not numbers:
                raise DatasetError(list_file, f"image name {rel!r} carries no frame number")
            groups.setdefault(parts[0], []).append((int(numbers[-1]), image, values))
        other = "test" if split == "train" else "train"
        listed = {self.scene_dir / rel for rel, _ in self._list(other)}
        sequences = []
        for name in sorted(groups, key=_natural_key):
            frames = sorted(groups[name], key=lambda f: f[0])
            folder = self.scene_dir / name
            if not folder.is_dir():
                raise DatasetError(
                    folder, f"sequence folder (listed in {list_file.name}) does not exist"
                )
            for _, image, _ in frames:
                if not image.is_file():
                    raise DatasetError(
                        image, f"image listed with a pose in {list_file.name} is missing"
                    )
            listed.update(f[1] for f in frames)
            unposed = sorted(
                p
                for p in folder.iterdir()
                if p.suffix.lower() in _IMAGE_SUFFIXES and p not in listed
            )
            if unposed:
                raise DatasetError(
                    unposed[0],
                    f"image without a pose: listed in neither dataset_train.txt nor "
                    f"dataset_test.txt ({len(unposed)} such image(s) in {name})",
                )
            values = torch.stack([f[2] for f in frames])
            q = quaternion_wxyz_to_xyzw(values[:, 3:])
            if self.quaternion == "world_to_camera":
                q = quaternion_conjugate(q)
            poses = pose_from_translation_quaternion(values[:, :3], q, name=str(list_file))
            stamps = torch.tensor([f[0] for f in frames], dtype=torch.int64)
            sequences.append(
                Sequence(name, [f[1] for f in frames], poses, stamps, list_file, "frame")
            )
        return sequences


def _check_image_path(path: Path, lineno: int, rel: str) -> None:
    """``DatasetError`` unless ``rel`` is ``FOLDER/IMAGE``, two plain names inside the scene."""
    parts = rel.split("/")
    problem = None
    if len(parts) != 2:
        problem = "is not 'seqN/frameXXXXX.png'"
    else:
        for part in parts:
            try:
                plain_name(part)
            except ValueError as err:
                problem = f"is not 'seqN/frameXXXXX.png' inside the scene ({err})"
                break
    if problem is not None:
        raise DatasetError(path, f"line {lineno}: image path {rel!r} {problem}")


def _natural_key(name: str) -> tuple:
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))
