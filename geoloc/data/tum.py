"""TUM-format posed sequences (a user's own video) on disk.

Layout: ``<root>/<scene>/train.txt`` and ``test.txt`` list sequence folder names, one per
line; each ``<root>/<scene>/<sequence>/`` holds ``poses.txt`` and the images, named by
their timestamp (``<timestamp>.png`` or ``.jpg``; ``image_dir="rgb"`` reads them from a
subfolder instead). ``poses.txt`` lines are ``timestamp tx ty tz qx qy qz qw``: seconds,
the camera-to-world translation and a unit quaternion in x-y-z-w order (TUM's and
geoloc's); ``#`` starts a comment. Images and poses are matched by exact timestamp, read as
decimal seconds with at most 6 decimals and kept as integer microseconds (``stamps``), so
``"1305031102.175304"`` in a file name matches ``1305031102.175304`` in ``poses.txt``.
"""

from __future__ import annotations

from decimal import Decimal, InvalidOperation
from pathlib import Path

import torch

from geoloc.data.errors import DatasetError
from geoloc.data.scene import Scene, Split
from geoloc.data.sequence import Sequence
from geoloc.geometry import pose_from_translation_quaternion

__all__ = ["TumScene", "parse_seconds", "read_tum_poses"]

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


def parse_seconds(text: str) -> int:
    """Decimal seconds ``"12.345678"`` to integer microseconds; ``ValueError`` if not exact."""
    try:
        us = Decimal(text) * 1_000_000
    except InvalidOperation:
        raise ValueError(f"timestamp {text!r} is not a number") from None
    if not us.is_finite() or us != us.to_integral_value():
        raise ValueError(f"timestamp {text!r} is not a whole number of microseconds")
    return int(us)


def read_tum_poses(path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """``(stamps int64 microseconds (M,), [t, q xyzw] float64 (M, 7))`` from a TUM pose file."""
    if not path.is_file():
        raise DatasetError(path, "pose file is missing")
    stamps: list[int] = []
    rows: list[list[float]] = []
    seen: dict[int, int] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 8:
            raise DatasetError(
                path,
                f"line {lineno}: expected 'timestamp tx ty tz qx qy qz qw', got {len(parts)} fields",
            )
        try:
            stamp = parse_seconds(parts[0])
            values = [float(v) for v in parts[1:]]
        except ValueError as err:
            raise DatasetError(path, f"line {lineno}: {err}") from None
        if stamp in seen:
            raise DatasetError(
                path, f"line {lineno}: duplicate timestamp {parts[0]} (also on line {seen[stamp]})"
            )
        seen[stamp] = lineno
        stamps.append(stamp)
        rows.append(values)
    if not rows:
        raise DatasetError(path, "pose file has no poses")
    return torch.tensor(stamps, dtype=torch.int64), torch.tensor(rows, dtype=torch.float64)


def read_sequence_list(path: Path) -> list[str]:
    """Sequence folder names, one per line, from ``train.txt`` / ``test.txt``."""
    if not path.is_file():
        raise DatasetError(path, "split file is missing")
    names = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    if not names:
        raise DatasetError(path, "split file lists no sequences")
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

    def _read_sequence(self, name: str) -> Sequence:
        folder = self.scene_dir / name
        if not folder.is_dir():
            raise DatasetError(folder, "sequence folder (named in the split file) does not exist")
        image_folder = folder / self.image_dir
        if not image_folder.is_dir():
            raise DatasetError(image_folder, "image folder does not exist")
        pose_file = folder / "poses.txt"
        stamps, values = read_tum_poses(pose_file)
        images: dict[int, Path] = {}
        for entry in image_folder.iterdir():
            if entry.suffix.lower() not in _IMAGE_SUFFIXES:
                continue
            try:
                stamp = parse_seconds(entry.stem)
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
                f"pose without an image: no image for timestamp {missing[0] / 1e6:.6f} "
                f"({len(missing)} such pose(s))",
            )
        order = torch.argsort(stamps)
        stamps, values = stamps[order], values[order]
        try:
            poses = pose_from_translation_quaternion(values[:, :3], values[:, 3:], name="pose")
        except ValueError as err:
            raise DatasetError(pose_file, str(err)) from None
        return Sequence(name, [images[s] for s in stamps.tolist()], poses, stamps, pose_file, "us")
