"""The dataset registry: each dataset name and the :class:`~geoloc.data.scene.Scene` loader
that reads it. ``geoloc --dataset`` offers exactly these names.

Which function to use: :func:`open_scene`; :data:`DATASETS` maps a name to its loader class.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from geoloc.data.cambridge import Cambridge
from geoloc.data.robotcar import RobotCar
from geoloc.data.scene import Scene
from geoloc.data.seven_scenes import SevenScenes
from geoloc.data.tum import TumScene

__all__ = ["DATASETS", "open_scene"]

DATASETS: dict[str, type[Scene]] = {
    cls.dataset: cls for cls in (SevenScenes, Cambridge, RobotCar, TumScene)
}


def open_scene(dataset: str, root: str | Path, scene_name: str, **options: Any) -> Scene:
    """Open ``scene_name`` of ``dataset`` (one of :data:`DATASETS`) under ``root``.

    Options (all datasets): ``normalize_translation`` (bool), ``translation_stats``
    (``(mean, std)``), ``translation_scale`` (``"isotropic"``, default, or ``"per_axis"``),
    ``cache_dir``. 7-Scenes: ``orthonormalize``. Cambridge:
    ``quaternion="world_to_camera" | "camera_to_world"``. RobotCar: ``size``,
    ``train_dates``, ``test_dates``. Nothing is decoded here: frames and poses are listed
    and checked, and the splits are read when first asked for.
    """
    if dataset not in DATASETS:
        raise ValueError(f"dataset: expected one of {', '.join(DATASETS)}, got {dataset!r}")
    return DATASETS[dataset](root, scene_name, **options)
