"""What ``scene.json`` of an imported scene says: units, the world change, the source names.

``geoloc import`` writes, beside the 7-Scenes layout, a ``scene.json`` whose ``"generator"``
is ``"geoloc import"``. Its ``"translation_unit"`` is ``"m"`` or ``"model units"`` (no scale
given); ``"conversion" -> "world"`` holds the scale (metres per source unit, or null) and the
3x3 rotation that took the source's world to the scene's (gravity alignment; the identity
without ``--gravity``); ``"sequences" -> SEQ -> "source_names"`` the source name of every
frame. Scenes of any other origin are in metres.

Conventions: a source pose ``P`` becomes the scene's ``G (s P)``: the translation is scaled by
``s`` first, then the world rotated by ``G`` about the origin (:func:`to_scene_frame`). The
same map serves estimates that another tool made in the source's frame (``geoloc score
--source-frame``).

Which function to use: :func:`translation_unit` (any scene), :func:`read_import_record`,
:func:`source_names`, :func:`to_scene_frame`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pypose as pp
import torch

from geoloc.data.errors import DatasetError
from geoloc.geometry import affine_translation, compose, matrix_to_pose

__all__ = [
    "GENERATOR",
    "MODEL_UNITS",
    "read_import_record",
    "source_names",
    "to_scene_frame",
    "translation_unit",
]

GENERATOR = "geoloc import"
MODEL_UNITS = "model units"


def read_import_record(scene_dir: str | Path) -> dict[str, Any] | None:
    """The ``scene.json`` of a scene ``geoloc import`` wrote, or None for any other scene."""
    path = Path(scene_dir) / "scene.json"
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DatasetError(path, f"cannot read scene.json: {err}") from None
    if not isinstance(record, dict) or record.get("generator") != GENERATOR:
        return None
    return record


def translation_unit(root: str | Path, scene: str) -> str:
    """``"m"``, or ``"model units"`` for an imported scene without a metric scale."""
    record = read_import_record(Path(root) / scene)
    return str(record.get("translation_unit", "m")) if record else "m"


def source_names(scene_dir: str | Path) -> dict[str, str]:
    """Source name -> the scene's image name (``seq-01/frame-000000.color.png``); empty for
    scenes ``geoloc import`` did not write."""
    record = read_import_record(scene_dir)
    if record is None:
        return {}
    out = {}
    for seq, info in record["sequences"].items():
        for i, name in enumerate(info["source_names"]):
            out[name] = f"{seq}/frame-{i:06d}.color.png"
    return out


def world_change(record: dict[str, Any]) -> tuple[float, pp.LieTensor]:
    """``(s, G)`` of an import record: metres per source unit (1 when not given) and the rotation."""
    world = record["conversion"]["world"]
    scale = world.get("scale_m_per_unit")
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor(world["rotation"], dtype=torch.float64)
    return (1.0 if scale is None else float(scale)), matrix_to_pose(T, name="world rotation")


def to_scene_frame(poses: pp.LieTensor, scale: float, rotation: pp.LieTensor) -> pp.LieTensor:
    """Source-frame camera-to-world poses in the scene's frame: ``G (s P)``."""
    return compose(rotation, affine_translation(pp.SE3(poses.tensor().double()), scale))
