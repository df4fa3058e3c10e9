"""Depth maps and intrinsics of a scene's frames, for views rendered from depth.

Conventions: depth is z-depth in metres, ``float32 (H, W)``, ``0`` where unknown. A
7-Scenes-format scene (7-Scenes itself, ``geoloc synth``'s scenes, an imported scene given
depth maps) keeps ``frame-XXXXXX.depth.png`` beside each ``frame-XXXXXX.color.png``: 16-bit
millimetres, ``0`` and ``65535`` unknown. Intrinsics ``(fx, fy, cx, cy)`` with OpenCV pixel
centres, at the size ``(width, height)`` they were stated for, come from the scene's
``scene.json`` (``"intrinsics"``: ``fx, fy, cx, cy, width, height``, as ``geoloc synth``
writes) or, without one, are 7-Scenes' documented 585, 585, 320, 240 at 640x480 (those of
its depth camera; docs/datasets.md says why they only approximate the colour camera's).
Cambridge Landmarks, RobotCar and TUM-format sequences have no depth: :func:`scene_depth`
refuses them, naming the dataset.

Which function to use: :func:`scene_depth` (checks every frame's depth file exists), then
:meth:`SceneDepth.read` per frame and :meth:`SceneDepth.intrinsics_at` per frame size;
:func:`scene_intrinsics` for the intrinsics alone (depth maps kept elsewhere).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from geoloc.data.errors import DatasetError, read_text
from geoloc.data.images import read_depth16
from geoloc.data.scene import Scene
from geoloc.data.sequence import Sequence

__all__ = ["SEVEN_SCENES_INTRINSICS", "SceneDepth", "depth_path", "scene_depth", "scene_intrinsics"]

SEVEN_SCENES_INTRINSICS = (585.0, 585.0, 320.0, 240.0, 640, 480)
"""``(fx, fy, cx, cy, width, height)`` of 7-Scenes (the dataset's documented values)."""

_INVALID_MM = 65535
_COLOR = ".color.png"


def depth_path(image_path: Path) -> Path:
    """The depth map beside a 7-Scenes-format colour image."""
    name = image_path.name
    if not name.endswith(_COLOR):
        raise DatasetError(image_path, f"not a frame-XXXXXX{_COLOR} image: no depth map beside it")
    return image_path.with_name(name[: -len(_COLOR)] + ".depth.png")


@dataclass(frozen=True)
class SceneDepth:
    """Where a scene's depth maps are, and its intrinsics ``(fx, fy, cx, cy)`` at ``size``."""

    fx: float
    fy: float
    cx: float
    cy: float
    size: tuple[int, int]  # (width, height) the intrinsics are stated for
    source: str  # where the intrinsics come from (named in errors and logs)

    def read(self, image_path: Path) -> np.ndarray:
        """The depth map of the frame ``image_path``: metres, ``float32 (H, W)``, 0 unknown."""
        path = depth_path(image_path)
        mm = read_depth16(path)
        if (mm.shape[1], mm.shape[0]) != self.size:
            raise DatasetError(
                path,
                f"depth map is {mm.shape[1]}x{mm.shape[0]} but the intrinsics ({self.source}) "
                f"are for {self.size[0]}x{self.size[1]}",
            )
        depth = mm.astype(np.float32) / 1000.0
        depth[mm == _INVALID_MM] = 0.0
        return depth

    def intrinsics_at(self, width: int, height: int) -> torch.Tensor:
        """``K`` (3x3, float64) for frames resized to ``width x height`` (pixel centres kept)."""
        sx, sy = width / self.size[0], height / self.size[1]
        return torch.tensor(
            [
                [self.fx * sx, 0.0, (self.cx + 0.5) * sx - 0.5],
                [0.0, self.fy * sy, (self.cy + 0.5) * sy - 0.5],
                [0.0, 0.0, 1.0],
            ],
            dtype=torch.float64,
        )


def _intrinsics(scene_dir: Path) -> tuple[tuple[float, float, float, float, int, int], str]:
    path = scene_dir / "scene.json"
    if not path.is_file():
        return SEVEN_SCENES_INTRINSICS, "7-Scenes' documented intrinsics"
    try:
        k = json.loads(read_text(path, "scene.json"))["intrinsics"]
        values = tuple(float(k[key]) for key in ("fx", "fy", "cx", "cy"))
        size = (int(k["width"]), int(k["height"]))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise DatasetError(
            path,
            "views rendered from depth need 'intrinsics' with fx, fy, cx, cy, width and height "
            f"(as geoloc synth writes them): {err!r}",
        ) from None
    fx, fy, cx, cy = values
    if not (fx > 0 and fy > 0 and size[0] > 0 and size[1] > 0):
        raise DatasetError(path, f"intrinsics: need fx, fy, width, height > 0, got {k!r}")
    return (fx, fy, cx, cy, *size), str(path)


def scene_intrinsics(scene_dir: Path) -> SceneDepth:
    """The intrinsics of a 7-Scenes-format scene's frames (``scene.json``'s, else 7-Scenes')."""
    (fx, fy, cx, cy, w, h), source = _intrinsics(scene_dir)
    return SceneDepth(fx, fy, cx, cy, (w, h), source)


def scene_depth(scene: Scene, sequences: list[Sequence]) -> SceneDepth:
    """The depth of ``scene``'s frames in ``sequences``; every frame must have a depth map.

    Raises ``ValueError`` naming the dataset for a dataset without depth, and
    :class:`DatasetError` naming the first frame whose depth map is missing.
    """
    scene_dir = getattr(scene, "scene_dir", None)
    if scene.dataset != "7scenes" or not isinstance(scene_dir, Path):
        raise ValueError(
            f"data.novel_views: the {scene.dataset} dataset has no depth maps; views rendered "
            "from depth need a scene with depth (7scenes, geoloc synth's scenes, or a "
            "7-Scenes-format scene with frame-XXXXXX.depth.png files)"
        )
    for seq in sequences:
        for image in seq.image_paths:
            if not depth_path(image).is_file():
                raise DatasetError(
                    depth_path(image),
                    "no depth map for this frame: data.novel_views needs one beside every "
                    "training image (turn it off for a scene without depth)",
                )
    (fx, fy, cx, cy, w, h), source = _intrinsics(scene_dir)
    return SceneDepth(fx, fy, cx, cy, (w, h), source)
