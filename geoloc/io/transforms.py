"""``transforms.json`` captures (nerfstudio, instant-ngp; Polycam, Record3D and other phone apps).

The format: a JSON object with a ``frames`` list. Each frame has ``file_path`` (relative to the
JSON file's folder, or absolute; a path without an extension that does not exist is tried with
``.png``, as instant-ngp does) and ``transform_matrix``, the camera-to-world pose as 4 rows of 4
numbers (3 rows are accepted, the last row ``0 0 0 1`` implied) in the **OpenGL camera**
convention: x right, y up, z backwards (the camera looks along its ``-z``). Intrinsics are
shared at the top level or given per frame, with the same keys: ``camera_model``, ``fl_x``,
``fl_y``, ``cx``, ``cy``, ``w``, ``h``, ``k1``-``k4``, ``p1``, ``p2``, ``camera_angle_x``,
``camera_angle_y`` (:data:`INTRINSIC_KEYS`); a frame's own value wins. Other top-level keys
(``applied_transform``, ``aabb_scale``, ...) are kept as they are.

Conventions: :meth:`TransformsFile.poses` returns geoloc's camera-to-world poses with the
OpenCV camera (x right, y down, z forward): the rotation block must be a rotation (within
:data:`geoloc.geometry.ORTHONORMAL_ATOL`, or projected onto one with ``orthonormalize=True``
when it is off by at most :data:`geoloc.geometry.ORTHONORMALIZE_MAX`), then
:func:`geoloc.geometry.opengl_to_opencv` turns the camera. The world frame is the file's.

Every problem raises :class:`~geoloc.io.FormatError` naming the file and, for a frame, its
index and the line of its ``file_path``: invalid JSON (with its line), no ``frames`` or an
empty list, a frame without ``file_path`` or ``transform_matrix``, a matrix of the wrong
shape, with a value that is not finite, or that is not rigid (a scaled or sheared rotation
block, a bottom row other than ``0 0 0 1``), an unsupported ``camera_model`` (a panorama).

Which function to use: :func:`read_transforms`, then :meth:`TransformsFile.poses`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pypose as pp
import torch

from geoloc.geometry import ORTHONORMAL_ATOL, matrix_to_pose, opengl_to_opencv
from geoloc.io.errors import FormatError
from geoloc.io.text import read_text

__all__ = [
    "CAMERA_MODELS",
    "INTRINSIC_KEYS",
    "TransformsFile",
    "TransformsFrame",
    "read_transforms",
]

INTRINSIC_KEYS = (
    "camera_model",
    "fl_x",
    "fl_y",
    "cx",
    "cy",
    "w",
    "h",
    "k1",
    "k2",
    "k3",
    "k4",
    "p1",
    "p2",
    "camera_angle_x",
    "camera_angle_y",
)
"""The keys of a camera's intrinsics, at the top level (shared) or in a frame (its own)."""

CAMERA_MODELS = (
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "OPENCV_FISHEYE",
    "FISHEYE624",
)
"""The ``camera_model`` values read: perspective and fisheye cameras (nerfstudio's names)."""


@dataclass(frozen=True)
class TransformsFrame:
    """One frame: ``file_path`` as written, ``image`` resolved, ``matrix`` float64 ``(4, 4)``
    (OpenGL camera, camera-to-world, as stored), ``intrinsics`` the shared ones updated with the
    frame's own, ``where`` (``"frames[3] (line 40)"``) for messages."""

    index: int
    file_path: str
    image: Path
    matrix: torch.Tensor
    intrinsics: dict[str, Any]
    where: str


@dataclass(frozen=True)
class TransformsFile:
    """A parsed ``transforms.json``: ``camera`` (the shared intrinsics), ``frames`` in file order,
    ``extra`` (the other top-level keys) and whether any frame has intrinsics of its own."""

    path: Path
    camera: dict[str, Any]
    frames: list[TransformsFrame]
    extra: dict[str, Any]
    per_frame_intrinsics: bool

    def poses(self, *, orthonormalize: bool = False) -> pp.LieTensor:
        """Camera-to-world SE3 float64 ``(M,)`` with the OpenCV camera, in frame order."""
        out = []
        for f in self.frames:
            try:
                out.append(
                    matrix_to_pose(
                        f.matrix,
                        orthonormalize=orthonormalize,
                        atol=ORTHONORMAL_ATOL,
                        name="transform_matrix",
                    ).tensor()
                )
            except ValueError as err:
                raise FormatError(self.path, f"{f.where}: not a rigid transform: {err}") from None
        return opengl_to_opencv(pp.SE3(torch.stack(out)))


def _line_of(text: str, needle: str) -> int | None:
    """The 1-based line of the only occurrence of ``needle`` in ``text``, if there is one."""
    at = text.find(needle)
    if at < 0 or text.find(needle, at + 1) >= 0:
        return None
    return text.count("\n", 0, at) + 1


def _matrix(value: Any, where: str, path: Path) -> torch.Tensor:
    rows = value if isinstance(value, list) else None
    if (
        rows is None
        or len(rows) not in (3, 4)
        or not all(isinstance(r, list) and len(r) == 4 for r in rows)
    ):
        raise FormatError(
            path, f"{where}: transform_matrix must be 4 rows of 4 numbers (or 3 rows)"
        )
    try:
        numbers = [[float(v) for v in r] for r in rows]
    except (TypeError, ValueError):
        raise FormatError(
            path, f"{where}: transform_matrix holds a value that is not a number"
        ) from None
    if not all(math.isfinite(v) for r in numbers for v in r):
        raise FormatError(path, f"{where}: transform_matrix holds a value that is not finite")
    if len(numbers) == 3:
        numbers.append([0.0, 0.0, 0.0, 1.0])
    return torch.tensor(numbers, dtype=torch.float64)


def _check_camera_model(intrinsics: dict[str, Any], where: str, path: Path) -> None:
    model = intrinsics.get("camera_model")
    if model is not None and model not in CAMERA_MODELS:
        raise FormatError(
            path,
            f"{where}unsupported camera_model {model!r} (read: {', '.join(CAMERA_MODELS)}; "
            "panoramas are not perspective cameras)",
        )


def read_transforms(path: str | os.PathLike) -> TransformsFile:
    """Parse ``transforms.json`` (see the module rules); images are resolved, not opened."""
    path = Path(path)
    text = read_text(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise FormatError(
            path, f"invalid JSON: {err.msg} (column {err.colno})", err.lineno
        ) from None
    if not isinstance(data, dict):
        raise FormatError(path, "expected a JSON object with a 'frames' list")
    frames = data.get("frames")
    if not isinstance(frames, list):
        raise FormatError(path, "no 'frames' list: not a transforms.json capture")
    if not frames:
        raise FormatError(path, "'frames' is empty: the capture has no posed images")
    camera = {k: data[k] for k in INTRINSIC_KEYS if k in data}
    _check_camera_model(camera, "", path)
    extra = {k: v for k, v in data.items() if k != "frames" and k not in INTRINSIC_KEYS}
    out = []
    own = False
    for i, frame in enumerate(frames):
        where = f"frames[{i}]"
        if not isinstance(frame, dict):
            raise FormatError(
                path, f"{where}: expected an object with file_path and transform_matrix"
            )
        file_path = frame.get("file_path")
        if not isinstance(file_path, str) or not file_path:
            raise FormatError(path, f"{where}: no file_path")
        line = _line_of(text, json.dumps(file_path))
        if line is not None:
            where = f"{where} (line {line})"
        if "transform_matrix" not in frame:
            raise FormatError(path, f"{where}: {file_path}: no transform_matrix")
        matrix = _matrix(frame["transform_matrix"], f"{where}: {file_path}", path)
        mine = {k: frame[k] for k in INTRINSIC_KEYS if k in frame}
        _check_camera_model(mine, f"{where}: ", path)
        own = own or bool(mine)
        image = Path(file_path)
        if not image.is_absolute():
            image = path.parent / image
        if (
            not image.suffix
            and not image.exists()
            and image.with_name(image.name + ".png").exists()
        ):
            image = image.with_name(image.name + ".png")
        out.append(TransformsFrame(i, file_path, image, matrix, {**camera, **mine}, where))
    return TransformsFile(path, camera, out, extra, own)
