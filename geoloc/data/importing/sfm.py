"""The SfM structure an imported COLMAP scene keeps: 3D points and each frame's 2D observations.

When the COLMAP model has a ``points3D`` file, ``geoloc import colmap`` writes, beside the
frames, ``OUT/NAME/sfm/``:

- ``points3D.npy``: ``(N, 3)`` float64, the points in the scene's world (scaled and rotated
  as the poses are: ``G (s X)``, :mod:`~geoloc.data.importing.record`);
- ``observations_xy.npy``: ``(M, 2)`` float64, pixel coordinates with OpenCV's pixel
  centres at the scene's image size (COLMAP's less 0.5, then scaled when the import resized);
- ``observations_point.npy``: ``(M,)`` int64, the row of ``points3D.npy`` each observes;
- ``observations_frame.npy``: ``(M,)`` int64, the index into ``index.json``'s ``"frames"``
  (the scene's image names, ``seq-01/frame-000000.color.png``) of the frame it is in;
- ``index.json``: those frame names, the counts and the conventions.

Only the frames the scene kept are listed, with the 2D points COLMAP triangulated. Every file
is plain numpy (``np.load(allow_pickle=False)``) and written inside the import's temporary
folder, so it appears with the scene or not at all.

Which function to use: :func:`write_scene_sfm` (the importer), :func:`read_scene_sfm` (the
scene map's builder).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pypose as pp
import torch

from geoloc.data.errors import DatasetError
from geoloc.data.importing.grouping import OutputSequence
from geoloc.geometry import transform_points
from geoloc.io import write_json
from geoloc.io.colmap_tracks import ColmapTracks

__all__ = ["SFM_FOLDER", "SceneSfm", "read_scene_sfm", "write_scene_sfm"]

SFM_FOLDER = "sfm"
_FILES = ("points3D", "observations_xy", "observations_point", "observations_frame")


@dataclass(frozen=True)
class SceneSfm:
    """An imported scene's points ``(N, 3)`` and, per image name, ``(xy (M, 2), row (M,))``."""

    points: np.ndarray
    observations: dict[str, tuple[np.ndarray, np.ndarray]]
    folder: Path


def write_scene_sfm(
    tmp: Path,
    tracks: ColmapTracks,
    numbered: list[tuple[str, int, OutputSequence]],
    scale: float,
    rotation: pp.LieTensor,
    source_size: tuple[int, int],
    size: tuple[int, int],
) -> dict[str, Any]:
    """Write ``tmp/sfm/`` for the kept frames; returns what ``scene.json`` records of it."""
    folder = tmp / SFM_FOLDER
    folder.mkdir()
    sx, sy = size[0] / source_size[0], size[1] / source_size[1]
    names, xy, rows, frame = [], [], [], []
    for seq_folder, _, seq in numbered:
        for i, f in enumerate(seq.frames):
            obs = tracks.observations.get(f.name)
            names.append(f"{seq_folder}/frame-{i:06d}.color.png")
            if obs is None or not len(obs[1]):
                continue
            uv = obs[0] - 0.5  # COLMAP's pixel centres at +0.5
            xy.append(np.stack([(uv[:, 0] + 0.5) * sx - 0.5, (uv[:, 1] + 0.5) * sy - 0.5], 1))
            rows.append(obs[1])
            frame.append(np.full(len(obs[1]), len(names) - 1, dtype=np.int64))
    points = transform_points(rotation, torch.from_numpy(tracks.xyz) * scale).numpy()
    arrays = {
        "points3D": points.astype(np.float64),
        "observations_xy": np.concatenate(xy) if xy else np.zeros((0, 2)),
        "observations_point": np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64),
        "observations_frame": np.concatenate(frame) if frame else np.zeros(0, dtype=np.int64),
    }
    for key, value in arrays.items():
        np.save(folder / f"{key}.npy", value, allow_pickle=False)
    record = {
        "points": len(points),
        "observations": len(arrays["observations_point"]),
        "pixels": "OpenCV pixel centres at the scene's image size",
        "world": "the scene's (scaled and rotated as the poses)",
    }
    write_json(folder / "index.json", {**record, "frames": names})
    return {"folder": SFM_FOLDER, **record}


def read_scene_sfm(scene_dir: str | Path) -> SceneSfm | None:
    """``scene_dir/sfm/`` as :class:`SceneSfm`, or None when the scene has no such folder.

    A missing, truncated or inconsistent file raises :class:`DatasetError` naming it.
    """
    folder = Path(scene_dir) / SFM_FOLDER
    if not folder.is_dir():
        return None
    index_path = folder / "index.json"
    try:
        frames = json.loads(index_path.read_text(encoding="utf-8"))["frames"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DatasetError(index_path, f"cannot read the SfM index: {err}") from None
    arrays = {}
    for key in _FILES:
        path = folder / f"{key}.npy"
        try:
            arrays[key] = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise DatasetError(
                path, f"cannot read (missing, truncated or not .npy): {err}"
            ) from None
    pts, xy = arrays["points3D"], arrays["observations_xy"]
    row, frame = arrays["observations_point"], arrays["observations_frame"]
    if pts.ndim != 2 or pts.shape[1] != 3 or xy.ndim != 2 or xy.shape[1] != 2:
        raise DatasetError(folder, f"points3D {pts.shape} / observations_xy {xy.shape}: bad shapes")
    if not (len(xy) == len(row) == len(frame)):
        raise DatasetError(folder, "observations_xy, _point and _frame differ in length")
    if len(row) and (
        row.min() < 0 or row.max() >= len(pts) or frame.min() < 0 or frame.max() >= len(frames)
    ):
        raise DatasetError(folder, "an observation refers to a point or frame that is not there")
    observations = {}
    for k, name in enumerate(frames):
        sel = frame == k
        observations[name] = (xy[sel], row[sel])
    return SceneSfm(pts, observations, folder)
