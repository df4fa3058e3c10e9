"""``geoloc prepare``: one entry point for every dataset's preprocessing.

- ``7scenes``, ``cambridge``, ``tum``: the frame cache of each scene named
  (:func:`geoloc.data.framecache.prepare_frames`: every frame decoded and resized once).
- ``robotcar``: demosaic, resize and interpolate the ground truth of the traverses
  (:func:`geoloc.data.robotcar_prepare.prepare_robotcar`, reported under ``dates``); with
  ``scenes`` (``loop``, ``full``, ...), then the frame cache of those scenes too.

Both resume: what is complete and current is kept, the rest is (re)done.

Which function to use: :func:`prepare`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from geoloc.data.framecache import check_size, prepare_frames
from geoloc.data.registry import DATASETS, open_scene
from geoloc.data.robotcar_prepare import prepare_robotcar

__all__ = ["prepare"]


def prepare(
    dataset: str,
    root: str | Path,
    *,
    scenes: list[str] | None = None,
    size: int = 256,
    workers: int = 2,
    dates: list[str] | None = None,
) -> dict[str, Any]:
    """Prepare ``dataset`` under ``root``; a JSON-able report of what was written and kept."""
    if dataset not in DATASETS:
        raise ValueError(f"dataset: expected one of {', '.join(DATASETS)}, got {dataset!r}")
    check_size(size)  # before anything is opened or decoded
    report: dict[str, Any] = {"dataset": dataset, "root": str(root), "size": size}
    if dataset == "robotcar":
        report["dates"] = prepare_robotcar(root, dates, size=size, workers=workers)["dates"]
    elif dates:
        raise ValueError(f"--date: only for robotcar, not {dataset}")
    elif not scenes:
        raise ValueError(f"--scene: name the {dataset} scene(s) to prepare")
    options: dict[str, Any] = {"size": size} if dataset == "robotcar" else {}
    report["scenes"] = {
        name: prepare_frames(open_scene(dataset, root, name, **options), size=size, workers=workers)
        for name in scenes or []
    }
    return report
