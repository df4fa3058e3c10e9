"""A ``transforms.json`` capture as a :class:`~geoloc.data.importing.build.Capture`.

Every frame is posed by its ``transform_matrix`` (camera-to-world, OpenGL camera) turned into
geoloc's OpenCV camera (:meth:`geoloc.io.TransformsFile.poses`) and named by its image's path
relative to the JSON file's folder (``images/frame_00001.png``); a ``file_path`` that leads
outside that folder (absolute, or climbing out with ``..``) is refused, naming the frame and
its line. Intrinsics are kept as the
file states them, shared (``"shared"``) or a frame's own (``"frame<index>"``), with the pinhole
``fx, fy, cx, cy`` where they can be derived: ``fl_x`` (or ``camera_angle_x`` and ``w``),
``fl_y`` (``fl_x`` when absent), ``cx``, ``cy`` (``w / 2``, ``h / 2`` when absent) with
nerfstudio's and instant-ngp's pixel centres at ``+0.5``, i.e. OpenCV's ``cx - 0.5``. A frame
whose intrinsics give ``w`` and ``h`` must have an image of that size. A focal length that is
not positive or a value that is not finite (Python's JSON reads ``NaN``) is refused; a camera
with lens distortion (a fisheye ``camera_model``, or non-zero ``k1``-``k4``, ``p1``, ``p2``)
is refused by the import unless ``allow_distortion``.

Which function to use: :func:`import_transforms` (``geoloc import transforms``);
:func:`read_capture` for the :class:`Capture` alone.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from geoloc.data.importing.build import Capture, ImportOptions, ImportResult, build_scene
from geoloc.data.importing.grouping import CaptureFrame
from geoloc.io import FormatError, read_transforms
from geoloc.io.transforms import TransformsFrame

__all__ = ["distortion", "import_transforms", "pinhole_from_transforms", "read_capture"]


def _number(intrinsics: dict[str, Any], key: str) -> float:
    value = float(intrinsics[key])
    if not math.isfinite(value):
        raise ValueError(f"{key} {value} is not finite")
    return value


def _focal(value: float, key: str) -> float:
    if not value > 0:
        raise ValueError(f"{key} {value} is not a positive focal length")
    return value


def pinhole_from_transforms(intrinsics: dict[str, Any]) -> dict[str, float] | None:
    """``fx, fy, cx, cy`` (OpenCV pixel centres) of a transforms.json camera, or None when the
    keys are absent or not numbers; ``ValueError`` for a focal length that is not positive or
    a value that is not finite (JSON as Python reads it allows ``NaN``)."""
    try:
        w = _number(intrinsics, "w") if "w" in intrinsics else None
        h = _number(intrinsics, "h") if "h" in intrinsics else None
        if "fl_x" in intrinsics:
            fx = _focal(_number(intrinsics, "fl_x"), "fl_x")
        elif "camera_angle_x" in intrinsics and w is not None:
            angle = _number(intrinsics, "camera_angle_x")
            if not 0 < angle < math.pi:
                raise ValueError(f"camera_angle_x {angle} is not in (0, pi)")
            fx = 0.5 * w / math.tan(0.5 * angle)
        else:
            return None
        fy = _focal(_number(intrinsics, "fl_y"), "fl_y") if "fl_y" in intrinsics else fx
        cx = _number(intrinsics, "cx") if "cx" in intrinsics else None if w is None else w / 2
        cy = _number(intrinsics, "cy") if "cy" in intrinsics else None if h is None else h / 2
    except TypeError:
        return None
    if cx is None or cy is None:
        return None
    return {"fx": fx, "fy": fy, "cx": cx - 0.5, "cy": cy - 0.5}


_FISHEYE_MODELS = ("OPENCV_FISHEYE", "FISHEYE624")
_COEFFICIENTS = ("k1", "k2", "k3", "k4", "p1", "p2")


def distortion(intrinsics: dict[str, Any]) -> dict[str, Any] | None:
    """How a transforms.json camera departs from a pinhole, or None: ``projection``
    (``"fisheye"`` for nerfstudio's fisheye models) and its non-zero ``coefficients``."""
    coefficients = {k: intrinsics[k] for k in _COEFFICIENTS if intrinsics.get(k, 0) != 0}
    fisheye = intrinsics.get("camera_model") in _FISHEYE_MODELS
    if not (fisheye or coefficients):
        return None
    return {"projection": "fisheye" if fisheye else "perspective", "coefficients": coefficients}


def _camera(intrinsics: dict[str, Any], file: Path, where: str) -> dict[str, Any]:
    for key, value in intrinsics.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise FormatError(file, f"{where}{key} {value} is not finite")
    try:
        pinhole = pinhole_from_transforms(intrinsics)
    except ValueError as err:
        raise FormatError(file, f"{where}{err}") from None
    return {"source": intrinsics, "pinhole": pinhole, "distortion": distortion(intrinsics)}


def _size(intrinsics: dict[str, Any], path: Path, where: str) -> tuple[int, int] | None:
    if "w" not in intrinsics or "h" not in intrinsics:
        return None
    try:
        return int(intrinsics["w"]), int(intrinsics["h"])
    except (TypeError, ValueError):
        raise FormatError(
            path, f"{where}: w and h must be integers, got {intrinsics['w']!r}, {intrinsics['h']!r}"
        ) from None


def _name(frame: TransformsFrame, file: Path) -> str:
    """The frame's image path relative to the folder of ``file``, which it must lie in."""
    folder = Path(os.path.normpath(file.parent))
    normal = Path(os.path.normpath(frame.image))
    if Path(frame.file_path).is_absolute() or not normal.is_relative_to(folder):
        raise FormatError(
            file,
            f"{frame.where}: file_path {frame.file_path!r} leads outside the folder {folder} "
            f"of {file.name} (an absolute path or '..'): give image paths relative to it, "
            "inside it",
        )
    return normal.relative_to(folder).as_posix()


def read_capture(file: str | Path, *, orthonormalize: bool = False) -> Capture:
    """The frames of ``file`` with their poses (OpenCV camera) and intrinsics."""
    capture = read_transforms(file)
    poses = capture.poses(orthonormalize=orthonormalize)
    frames = []
    cameras: dict[str, dict[str, Any]] = {}
    if capture.camera:
        cameras["shared"] = _camera(capture.camera, capture.path, "")
    seen: dict[str, str] = {}
    for f in capture.frames:
        own = set(f.intrinsics) - set(capture.camera) or any(
            f.intrinsics[k] != capture.camera[k] for k in capture.camera
        )
        key = f"frame{f.index}" if own else "shared"
        if key not in cameras:
            cameras[key] = _camera(f.intrinsics, capture.path, f"{f.where}: ")
        name = _name(f, capture.path)
        if name in seen:
            raise FormatError(capture.path, f"{f.where}: image {name} is also {seen[name]}")
        seen[name] = f.where
        frames.append(
            CaptureFrame(
                name=name,
                image=f.image,
                index=f.index,
                camera=key,
                size=_size(f.intrinsics, capture.path, f.where),
                source=capture.path,
                where=f.where,
            )
        )
    source = {
        "kind": "transforms",
        "file": str(capture.path.resolve()),
        "frames": len(capture.frames),
        "camera_model": capture.camera.get("camera_model"),
        "other_keys": capture.extra,
    }
    conversion = {
        "poses": "transform_matrix is camera-to-world with the OpenGL camera (x right, y up, z "
        "backwards); turned half a turn about the camera's x axis: P diag(1, -1, -1)",
        "intrinsics": "pinhole cx, cy with OpenCV pixel centres: the file's cx, cy less 0.5",
        "orthonormalize": orthonormalize,
    }
    return Capture(frames, poses, cameras, source, conversion, sources=(capture.path.parent,))


def import_transforms(
    file: str | Path,
    out: str | Path,
    name: str,
    options: ImportOptions | None = None,
    *,
    orthonormalize: bool = False,
) -> ImportResult:
    """Import the capture described by ``file`` (a transforms.json) as the scene ``out/name``."""
    return build_scene(read_capture(file, orthonormalize=orthonormalize), out, name, options)
