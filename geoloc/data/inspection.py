"""``geoloc inspect``: validate a scene on disk and summarize it as one JSON-able dict.

Checks, each failing with a :class:`~geoloc.data.errors.DatasetError` that names the file:
the split files and sequence folders exist; every image has a pose and every pose an image;
every pose is finite with an orthonormal rotation; timestamps are unique; every image is
complete (PNG/JPEG header and end marker, read without decoding; the first frame of each
sequence is decoded in full) and all share one size; every sequence holds a clip of
``steps`` frames. Motion and extent are in metres (translations denormalized).

Which function to use: :func:`inspect_scene`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from geoloc.data.errors import DatasetError
from geoloc.data.images import check_same_size, read_image
from geoloc.data.registry import open_scene
from geoloc.geometry import pose_errors

__all__ = ["inspect_scene"]


def _median(values: list[torch.Tensor]) -> float | None:
    v = torch.cat(values) if values else torch.empty(0)
    return float(torch.quantile(v.double(), 0.5)) if v.numel() else None


def inspect_scene(
    dataset: str, root: str | Path, scene_name: str, *, steps: int = 7, **options: Any
) -> dict[str, Any]:
    """Validate ``scene_name`` and return its summary (see ``docs/datasets.md`` for an example)."""
    if steps < 1:
        raise ValueError(f"steps: must be a positive integer, got {steps}")
    scene = open_scene(dataset, root, scene_name, **options)
    summary: dict[str, Any] = {
        "dataset": dataset,
        "root": str(root),
        "scene": scene_name,
        "frames": {},
        "sequences": {},
    }
    translations: list[torch.Tensor] = []
    step_t: list[torch.Tensor] = []
    step_r: list[torch.Tensor] = []
    for split in ("train", "val", "test"):
        if not scene.has_split(split):
            continue
        seqs = scene.raw_sequences(split)
        summary["frames"][split] = sum(len(s) for s in seqs)
        summary["sequences"][split] = [{"name": s.name, "frames": len(s)} for s in seqs]
        for seq in seqs:
            if len(seq) < steps:
                raise DatasetError(
                    seq.source,
                    f"sequence {seq.name!r} has {len(seq)} frames, fewer than a clip of {steps}",
                )
            read_image(seq.image_paths[0])
            poses = seq.poses
            translations.append(poses.tensor()[:, :3].to(torch.float64))
            if len(seq) > 1:
                t_err, r_err = pose_errors(poses[:-1], poses[1:])
                step_t.append(t_err)
                step_r.append(r_err)
    size = check_same_size(
        path
        for split in ("train", "val", "test")
        if scene.has_split(split)
        for seq in scene.raw_sequences(split)
        for path in seq.image_paths
    )
    t = torch.cat(translations)
    summary["image_size"] = {"width": size[0], "height": size[1]} if size else None
    summary["pose_extent_m"] = {
        "min": t.min(0).values.tolist(),
        "max": t.max(0).values.tolist(),
        "size": (t.max(0).values - t.min(0).values).tolist(),
    }
    summary["median_motion"] = {
        "translation_m": _median(step_t),
        "rotation_deg": _median(step_r),
    }
    stats = scene.translation_stats
    summary["translation_stats"] = (
        None if stats is None else {"mean": stats[0].tolist(), "std": stats[1].tolist()}
    )
    summary["steps"] = steps
    return summary
