"""Refine a file of poses from any method: a TUM trajectory or an hloc-style pose list.

The priors are paired with the image folder's frames: a TUM file's lines by stamp (the
frames' stamps, e.g. frame numbers for a 7-Scenes sequence folder, as ``geoloc eval``
writes them), a pose list's lines (``name qw qx qy qz tx ty tz``, world-to-camera) by image
file name (a listed name may carry folders: its last part is the file's name). A prior
without its image is an error naming the stamp or name and the file; frames without a prior
are not refined and not written.

``OUT/`` receives, each file written atomically: ``trajectory.txt`` (TUM, camera-to-world, the
priors' stamps; for a pose list the frames' stamps), ``frames.jsonl`` (one JSON object per
refined prior, in the poses file's order: ``index``, ``stamp``, ``source`` (the image),
``pose`` and ``prior`` ``[tx ty tz qx qy qz qw]``, and :meth:`FrameRefinement.record`'s
``refined``, ``reason``, ``inliers``, ``matches``, ``inlier_ratio``, ``reprojection_px``, and
``ms``) and ``refinement.json`` (:func:`refinement_summary`). ``OUT`` may not be inside the
image folder or the map.

Which function to use: :func:`refine_pose_file` (``geoloc refine``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pypose as pp
import torch

from geoloc.data.images import read_image
from geoloc.io import (
    FormatError,
    format_stamp,
    looks_like_pose_list,
    read_pose_list,
    read_tum,
    write_json,
    write_text,
    write_tum,
)
from geoloc.io.tum import StampUnit
from geoloc.mapping.refine import FrameRefinement, RefineOptions, Refiner, refinement_summary
from geoloc.mapping.store import SceneMap

__all__ = ["RefinedFile", "refine_pose_file"]


@dataclass(frozen=True)
class RefinedFile:
    """What :func:`refine_pose_file` wrote: the stamps, images and results, and the summary."""

    out: Path
    stamps: torch.Tensor
    images: list[Path]
    results: list[FrameRefinement]
    summary: dict[str, Any]


def _inside(path: Path, folder: Path) -> bool:
    path, folder = path.resolve(), folder.resolve()
    return path == folder or folder in path.parents


def _pair(
    poses_file: Path, images: list[Path], stamps: torch.Tensor, stamp_unit: StampUnit, fmt: str
) -> tuple[torch.Tensor, list[Path], pp.LieTensor]:
    if fmt not in ("auto", "tum", "list"):
        raise ValueError(f"format: expected auto, tum or list, got {fmt!r}")
    if fmt == "list" or (fmt == "auto" and looks_like_pose_list(poses_file)):
        names, priors = read_pose_list(poses_file)
        by_name = {p.name: (p, int(s)) for p, s in zip(images, stamps.tolist(), strict=True)}
        paired = []
        for name in names:
            base = name.replace("\\", "/").rsplit("/", 1)[-1]
            if base not in by_name:
                raise FormatError(poses_file, f"image {name!r}: no such image in the folder")
            paired.append(by_name[base])
        return (
            torch.tensor([s for _, s in paired], dtype=torch.int64),
            [p for p, _ in paired],
            priors,
        )
    prior_stamps, priors = read_tum(poses_file, stamp_unit=stamp_unit)
    by_stamp = {int(s): p for s, p in zip(stamps.tolist(), images, strict=True)}
    missing = [int(s) for s in prior_stamps.tolist() if int(s) not in by_stamp]
    if missing:
        raise FormatError(
            poses_file,
            f"stamp {format_stamp(missing[0], stamp_unit)}: no image in the folder has it "
            f"({len(missing)} of {len(prior_stamps)} priors have none)",
        )
    return prior_stamps, [by_stamp[int(s)] for s in prior_stamps.tolist()], priors


def refine_pose_file(
    scene_map: SceneMap | str | os.PathLike,
    images: list[Path],
    stamps: torch.Tensor,
    poses_file: str | os.PathLike,
    out: str | os.PathLike,
    *,
    stamp_unit: StampUnit = "frame",
    format: str = "auto",
    options: RefineOptions | None = None,
    map_dir: str | os.PathLike | None = None,
) -> RefinedFile:
    """Refine the priors of ``poses_file`` for the frames ``images`` (with their ``stamps``)
    against ``scene_map`` (a map or its folder) and write ``out`` (module doc)."""
    poses_file, out = Path(poses_file), Path(out)
    if not poses_file.is_file():
        raise FileNotFoundError(f"--poses {poses_file}: no such file")
    if not images:
        raise ValueError("images: no frames to refine")
    if isinstance(scene_map, str | os.PathLike):
        map_dir = scene_map
        scene_map = SceneMap.load(scene_map)
    folders = {images[0].parent: "the image folder"}
    if map_dir is not None:
        folders[Path(map_dir)] = "the map"
    for folder, what in folders.items():
        if _inside(out, folder):
            raise ValueError(f"--out {out}: inside {what} ({folder}); choose another folder")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    prior_stamps, paths, priors = _pair(poses_file, images, stamps, stamp_unit, format)
    refiner = Refiner(scene_map, options)
    results = [refiner.refine(read_image(p), priors[k]) for k, p in enumerate(paths)]
    poses = pp.SE3(torch.stack([r.pose.tensor() for r in results]))
    summary = refinement_summary(results)
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    for k, (s, p, r) in enumerate(zip(prior_stamps.tolist(), paths, results, strict=True)):
        record = {
            "index": k,
            "stamp": s if stamp_unit == "frame" else format_stamp(int(s), stamp_unit),
            "source": p.name,
            "pose": [round(v, 9) for v in r.pose.tensor().tolist()],
            "prior": [round(v, 9) for v in r.prior.tensor().tolist()],
            **r.record(),
            "ms": {k2: round(v, 3) for k2, v in r.ms.items()},
        }
        lines.append(json.dumps(record))
    write_tum(
        out / "trajectory.txt",
        prior_stamps,
        poses,
        stamp_unit=stamp_unit,
        header=f"refined against the map of {scene_map.scene.get('scene')} from {poses_file}",
    )
    write_text(out / "frames.jsonl", "\n".join(lines) + "\n")
    write_json(out / "refinement.json", summary)
    return RefinedFile(out, prior_stamps, paths, results, summary)
