"""A COLMAP model's structure: its 3D points with their ids, and each image's 2D observations.

:mod:`geoloc.io.colmap` reads what an import needs (cameras, poses, the points' positions);
this module reads what a scene map built from SfM needs: for every registered image, the 2D
points that COLMAP triangulated (``X Y POINT3D_ID`` with ``POINT3D_ID != -1``), and the id and
world position of every 3D point. The layouts are those of :mod:`geoloc.io.colmap`'s
docstring. Tracks (``points3D``'s ``IMAGE_ID POINT2D_IDX`` lists) are not read: the images'
observations say the same thing from the other side.

Conventions: 2D coordinates are kept as COLMAP stores them (the top-left pixel's centre at
``(0.5, 0.5)``); subtract 0.5 for OpenCV's pixel centres. Positions are in the model's world
and units.

Every problem raises :class:`~geoloc.io.FormatError` naming the file and the line or record:
the problems :mod:`geoloc.io.colmap` reports, a duplicate point id, and an observation of a
point id that ``points3D`` does not have.

Which function to use: :func:`read_colmap_tracks` (a model folder, either format).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoloc.io.colmap import (
    ModelFormat,
    _format_of,
    _image_records,
    _int,
    _Records,
    _text_records,
    read_colmap_model,
)
from geoloc.io.errors import FormatError
from geoloc.io.text import finite_number

__all__ = ["ColmapTracks", "read_colmap_tracks"]


@dataclass(frozen=True)
class ColmapTracks:
    """The 3D points (``point_ids`` ``(N,)`` int64, ``xyz`` ``(N, 3)`` float64) and, per image
    name, its triangulated 2D points: ``(xy (M, 2) float64, row (M,) int64)`` with ``row``
    indexing ``xyz``."""

    point_ids: np.ndarray
    xyz: np.ndarray
    observations: dict[str, tuple[np.ndarray, np.ndarray]]


def _points_text(path: Path) -> tuple[list[int], list[list[float]], list[str]]:
    ids, xyz, where = [], [], []
    for n, fields in _text_records(path, "POINT3D_ID X Y Z R G B ERROR TRACK..."):
        try:
            ids.append(_int(fields[0], "POINT3D_ID"))
            xyz.append([finite_number(v, "coordinate") for v in fields[1:4]])
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
        where.append(f"line {n}")
    return ids, xyz, where


def _points_binary(path: Path) -> tuple[list[int], list[list[float]], list[str]]:
    r = _Records(path)
    ids, xyz, where = [], [], []
    for _ in r.records():
        pid, x, y, z, _, _, _, _, track = r.take("<Q3d3BdQ")
        if not all(math.isfinite(v) for v in (x, y, z)):
            raise r.error(f"point coordinates {[x, y, z]} are not finite")
        r.skip(8 * track)
        ids.append(pid)
        xyz.append([x, y, z])
        where.append(r.where())
    return ids, xyz, where


def _observations_text(path: Path) -> dict[str, tuple[list[tuple[float, float]], list[int], str]]:
    out = {}
    for n, fields, values in _image_records(path):
        name = fields[9]
        xy, pid = [], []
        for k in range(0, len(values), 3):
            p = _int(values[k + 2], "POINT3D_ID")
            if p != -1:
                try:
                    xy.append((finite_number(values[k], "X"), finite_number(values[k + 1], "Y")))
                except ValueError as err:
                    raise FormatError(path, str(err), n + 1) from None
                pid.append(p)
        out[name] = (xy, pid, f"line {n + 1}")
    return out


def _observations_binary(path: Path) -> dict[str, tuple[list[tuple[float, float]], list[int], str]]:
    r = _Records(path)
    out = {}
    for _ in r.records():
        r.take("<i7di")
        name = r.name()
        (count,) = r.take("<Q")
        xy, pid = [], []
        for _ in range(count):
            x, y, p = r.take("<ddq")
            if p != -1:
                if not (math.isfinite(x) and math.isfinite(y)):
                    raise r.error(f"2D point ({x}, {y}) is not finite")
                xy.append((x, y))
                pid.append(p)
        out[name] = (xy, pid, r.where())
    return out


def read_colmap_tracks(
    folder: str | os.PathLike, *, format: ModelFormat | None = None
) -> ColmapTracks:
    """The points and observations of the model in ``folder``; it must have a ``points3D`` file.

    The model is first read and checked as :func:`geoloc.io.read_colmap_model` does.
    """
    model = read_colmap_model(folder, format=format)
    points_file = model.path("points3D")
    if not points_file.is_file():
        raise FormatError(
            points_file, "no points3D file: the model has no 3D points to build a map from"
        )
    _format_of(points_file)
    reader = _points_binary if model.format == "binary" else _points_text
    ids, xyz, where = reader(points_file)
    row: dict[int, int] = {}
    for k, pid in enumerate(ids):
        if pid in row:
            raise FormatError(
                points_file, f"{where[k]}: duplicate POINT3D_ID {pid} (also at {where[row[pid]]})"
            )
        row[pid] = k
    images_file = model.path("images")
    raw = (_observations_binary if model.format == "binary" else _observations_text)(images_file)
    observations = {}
    for name, (xy, pids, at) in raw.items():
        unknown = next((p for p in pids if p not in row), None)
        if unknown is not None:
            raise FormatError(
                images_file,
                f"{at}: image {name!r} observes POINT3D_ID {unknown}, which is not in "
                f"{points_file.name}",
            )
        observations[name] = (
            np.array(xy, dtype=np.float64).reshape(-1, 2),
            np.array([row[p] for p in pids], dtype=np.int64),
        )
    return ColmapTracks(
        point_ids=np.array(ids, dtype=np.int64),
        xyz=np.array(xyz, dtype=np.float64).reshape(-1, 3),
        observations=observations,
    )
