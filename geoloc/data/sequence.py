"""A posed image sequence: what every loader returns, one per recorded sequence.

Conventions: frames are in time order; ``poses[i]`` is the camera-to-world SE3 pose of
``image_paths[i]`` (float64, so absolute UTM coordinates keep centimetres; translations are
normalized when the scene says so); ``stamps[i]`` is an int64 key that is strictly increasing
along the sequence: the frame number for 7-Scenes and Cambridge (``stamp_unit="frame"``),
microseconds for RobotCar and TUM-format files (``stamp_unit="us"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pypose as pp
import torch

from geoloc.data.errors import DatasetError
from geoloc.io import StampUnit

__all__ = ["Sequence"]


@dataclass(frozen=True, eq=False)
class Sequence:
    """One sequence: ``name``, ``image_paths`` (M,), ``poses`` SE3 (M,), ``stamps`` int64 (M,).

    ``source`` is the folder or file the sequence was read from (named in errors).
    """

    name: str
    image_paths: list[Path]
    poses: pp.LieTensor
    stamps: torch.Tensor
    source: Path
    stamp_unit: StampUnit = "frame"

    def __post_init__(self) -> None:
        m = len(self.image_paths)
        if not isinstance(self.poses, pp.LieTensor) or self.poses.ltype != pp.SE3_type:
            raise DatasetError(self.source, "sequence poses must be a pypose SE3 LieTensor")
        if tuple(self.poses.shape[:-1]) != (m,) or tuple(self.stamps.shape) != (m,):
            raise DatasetError(
                self.source,
                f"sequence {self.name!r}: {m} images but poses of batch shape "
                f"{tuple(self.poses.shape[:-1])} and stamps of shape {tuple(self.stamps.shape)}",
            )
        if self.stamps.dtype != torch.int64:
            raise DatasetError(self.source, f"sequence {self.name!r}: stamps must be int64")
        if m == 0:
            raise DatasetError(self.source, f"sequence {self.name!r} has no frames")
        steps = self.stamps[1:] - self.stamps[:-1]
        if bool((steps <= 0).any()):
            i = int(torch.nonzero(steps <= 0)[0])
            what = "duplicate timestamps" if int(steps[i]) == 0 else "timestamps out of order"
            raise DatasetError(
                self.source,
                f"sequence {self.name!r}: {what}: {int(self.stamps[i])} ({self.image_paths[i].name}) "
                f"then {int(self.stamps[i + 1])} ({self.image_paths[i + 1].name})",
            )

    def __len__(self) -> int:
        return len(self.image_paths)

    def with_poses(self, poses: pp.LieTensor) -> Sequence:
        """The same frames with other poses (e.g. normalized translations)."""
        return Sequence(
            self.name, self.image_paths, poses, self.stamps, self.source, self.stamp_unit
        )
