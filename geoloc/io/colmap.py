"""COLMAP sparse models: ``cameras``, ``images`` and ``points3D``, text (``.txt``) or binary (``.bin``).

The formats, as COLMAP documents them ("Output Format" in its manual):

- ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` per line; ``cameras.bin``:
  ``uint64`` count, then per camera ``int32 id, int32 model_id, uint64 width, uint64 height``
  and the model's ``float64`` parameters.
- ``images.txt``: two lines per registered image, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID
  NAME`` and ``X Y POINT3D_ID ...`` (its 2D points, possibly an empty line);
  ``images.bin``: ``uint64`` count, then per image ``int32 id``, ``4 float64`` qvec,
  ``3 float64`` tvec, ``int32 camera_id``, the name as bytes ending with ``\\0``, ``uint64``
  number of points and ``(float64 x, float64 y, int64 point3D_id)`` per point.
- ``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...``;
  ``points3D.bin``: ``uint64`` count, then per point ``uint64 id``, ``3 float64`` xyz,
  ``3 uint8`` colour, ``float64`` error, ``uint64`` track length and ``(int32, int32)`` per
  track element. The file may be absent: geoloc needs only cameras and images.

All binary numbers are little-endian. ``#`` starts a comment line in the text files.

Conventions: COLMAP stores world-to-camera poses, ``x_c = R(q) x_w + t`` with ``qvec`` w first
(:attr:`ColmapImage.qvec`, kept as read); :meth:`ColmapModel.poses` converts them to geoloc's
camera-to-world poses (:func:`geoloc.geometry.pose_from_world_to_camera`). The camera frame is
COLMAP's, x right, y down, z forward, which is geoloc's. COLMAP places pixel centres at
``+0.5`` (the top-left pixel's centre is ``(0.5, 0.5)``): OpenCV's principal point is
``cx - 0.5, cy - 0.5`` (:meth:`ColmapCamera.pinhole`).

Every problem raises :class:`~geoloc.io.FormatError` naming the file and the line (text) or
the record and its byte offset (binary): a malformed line or truncated record, an unknown or
unsupported camera model, a wrong number of parameters, a focal length that is not positive,
a duplicate camera id, image id or
image name, an image whose camera is not in the cameras file, a quaternion that is not unit
(:data:`geoloc.geometry.UNIT_QUATERNION_ATOL`), a value that is not finite.

Which function to use: :func:`read_colmap_model` (a model folder, either format);
:func:`read_cameras`, :func:`read_images`, :func:`read_points3d` for single files.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pypose as pp
import torch

from geoloc.geometry import UNIT_QUATERNION_ATOL, pose_from_world_to_camera
from geoloc.io.errors import FormatError
from geoloc.io.text import finite_number, numbered_lines

__all__ = [
    "CAMERA_MODELS",
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "read_cameras",
    "read_colmap_model",
    "read_images",
    "read_points3d",
]

ModelFormat = Literal["text", "binary"]

_PARAMS = (
    ("SIMPLE_PINHOLE", "f cx cy"),
    ("PINHOLE", "fx fy cx cy"),
    ("SIMPLE_RADIAL", "f cx cy k"),
    ("RADIAL", "f cx cy k1 k2"),
    ("OPENCV", "fx fy cx cy k1 k2 p1 p2"),
    ("OPENCV_FISHEYE", "fx fy cx cy k1 k2 k3 k4"),
    ("FULL_OPENCV", "fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6"),
    ("FOV", "fx fy cx cy omega"),
    ("SIMPLE_RADIAL_FISHEYE", "f cx cy k"),
    ("RADIAL_FISHEYE", "f cx cy k1 k2"),
    ("THIN_PRISM_FISHEYE", "fx fy cx cy k1 k2 p1 p2 k3 k4 sx1 sy1"),
    ("RAD_TAN_THIN_PRISM_FISHEYE", "fx fy cx cy k0 k1 k2 k3 k4 k5 p0 p1 s0 s1 s2 s3"),
    ("SIMPLE_DIVISION", "f cx cy k"),
    ("DIVISION", "fx fy cx cy k"),
    ("SIMPLE_FISHEYE", "f cx cy"),
    ("FISHEYE", "fx fy cx cy"),
    ("EUCM", "fx fy cx cy alpha beta"),
)
CAMERA_MODELS: dict[str, tuple[int, tuple[str, ...]]] = {
    name: (model_id, tuple(params.split())) for model_id, (name, params) in enumerate(_PARAMS)
}
"""COLMAP's perspective camera models: name -> (model id, parameter names in order).

COLMAP's ``EQUIRECTANGULAR`` (id 17) is a spherical panorama, not a camera with a focal length
and principal point; geoloc does not read it.
"""

_MODEL_NAMES = {model_id: name for name, (model_id, _) in CAMERA_MODELS.items()}
_UNSUPPORTED = {"EQUIRECTANGULAR": 17}


@dataclass(frozen=True)
class ColmapCamera:
    """One camera: ``params`` in the order of :data:`CAMERA_MODELS` for its ``model``.

    ``where`` says where it was read (``"line 3"``, ``"record 0 (byte 8)"``).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]
    where: str

    def named_params(self) -> dict[str, float]:
        """The parameters by name, as COLMAP's documentation names them."""
        return dict(zip(CAMERA_MODELS[self.model][1], self.params, strict=True))

    def pinhole(self) -> dict[str, float]:
        """``fx, fy, cx, cy`` with OpenCV's pixel centres (COLMAP's principal point less 0.5)."""
        p = self.named_params()
        fx, fy = (p["f"], p["f"]) if "f" in p else (p["fx"], p["fy"])
        return {"fx": fx, "fy": fy, "cx": p["cx"] - 0.5, "cy": p["cy"] - 0.5}


@dataclass(frozen=True)
class ColmapImage:
    """One registered image: ``qvec`` ``(w, x, y, z)`` and ``tvec`` world-to-camera, as stored."""

    image_id: int
    qvec: tuple[float, float, float, float]
    tvec: tuple[float, float, float]
    camera_id: int
    name: str
    points2d: int
    where: str


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model: its cameras by id, its registered images in file order, its points.

    ``points3d`` is ``(N, 3)`` float64 (None when the model folder has no points3D file).
    """

    folder: Path
    format: ModelFormat
    cameras: dict[int, ColmapCamera]
    images: list[ColmapImage]
    points3d: np.ndarray | None

    def path(self, kind: Literal["cameras", "images", "points3D"]) -> Path:
        """The file of ``kind`` in this model's format."""
        return self.folder / f"{kind}{'.txt' if self.format == 'text' else '.bin'}"

    def poses(self) -> pp.LieTensor:
        """Camera-to-world SE3 float64 ``(M,)`` of :attr:`images`, in their order."""
        q = torch.tensor([im.qvec for im in self.images], dtype=torch.float64).reshape(-1, 4)
        t = torch.tensor([im.tvec for im in self.images], dtype=torch.float64).reshape(-1, 3)
        return pose_from_world_to_camera(q, t)


# --------------------------------------------------------------------------- text files


def _is_data(line: str) -> bool:
    stripped = line.strip()
    return bool(stripped) and not stripped.startswith("#")


def _text_records(path: Path, layout: str) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` of each data line, which must hold at least the fields that
    ``layout`` names (``"A B C..."``: ``C`` and what follows may be absent)."""
    needed = sum(1 for name in layout.split() if not name.endswith("..."))
    for n, line in numbered_lines(path):
        if not _is_data(line):
            continue
        fields = line.split()
        if len(fields) < needed:
            raise FormatError(path, f"expected '{layout}', got {len(fields)} fields", n)
        yield n, fields


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{what} {text!r} is not an integer") from None


def _camera(
    camera_id: int, model: str, width: int, height: int, params: tuple[float, ...], where: str
) -> ColmapCamera:
    if model in _UNSUPPORTED:
        raise ValueError(
            f"camera {camera_id}: unsupported camera model {model} (a spherical panorama; "
            "geoloc reads perspective cameras)"
        )
    if model not in CAMERA_MODELS:
        raise ValueError(
            f"camera {camera_id}: unsupported camera model {model!r} (known: "
            f"{', '.join(CAMERA_MODELS)})"
        )
    names = CAMERA_MODELS[model][1]
    if len(params) != len(names):
        raise ValueError(
            f"camera {camera_id}: model {model} has {len(names)} parameters "
            f"({', '.join(names)}), got {len(params)}"
        )
    if width <= 0 or height <= 0:
        raise ValueError(f"camera {camera_id}: image size {width}x{height} is not positive")
    bad = [v for v in params if not math.isfinite(v)]
    if bad:
        raise ValueError(f"camera {camera_id}: parameter {bad[0]} is not finite")
    for key, value in zip(names, params, strict=True):
        if key in ("f", "fx", "fy") and not value > 0:
            raise ValueError(f"camera {camera_id}: focal length {key} {value} is not positive")
    return ColmapCamera(camera_id, model, width, height, params, where)


def _check_quaternion(qvec: tuple[float, ...], image_id: int) -> None:
    norm = math.sqrt(sum(v * v for v in qvec))
    if abs(norm - 1) > UNIT_QUATERNION_ATOL:
        raise ValueError(
            f"image {image_id}: qvec {list(qvec)} is not a unit quaternion (norm {norm:.9g}, "
            f"off 1 by more than {UNIT_QUATERNION_ATOL:g})"
        )


def _read_cameras_text(path: Path) -> list[ColmapCamera]:
    cameras = []
    for n, fields in _text_records(path, "CAMERA_ID MODEL WIDTH HEIGHT PARAMS..."):
        try:
            camera_id = _int(fields[0], "CAMERA_ID")
            params = tuple(finite_number(v, "parameter") for v in fields[4:])
            cameras.append(
                _camera(
                    camera_id,
                    fields[1],
                    _int(fields[2], "WIDTH"),
                    _int(fields[3], "HEIGHT"),
                    params,
                    f"line {n}",
                )
            )
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
    return cameras


def _image(
    image_id: int,
    qvec: tuple[float, ...],
    tvec: tuple[float, ...],
    camera_id: int,
    name: str,
    points2d: int,
    where: str,
) -> ColmapImage:
    if not all(math.isfinite(v) for v in (*qvec, *tvec)):
        raise ValueError(f"image {image_id}: qvec {list(qvec)} or tvec {list(tvec)} is not finite")
    if not name:
        raise ValueError(f"image {image_id}: empty name")
    _check_quaternion(qvec, image_id)
    return ColmapImage(
        image_id=image_id,
        qvec=(qvec[0], qvec[1], qvec[2], qvec[3]),
        tvec=(tvec[0], tvec[1], tvec[2]),
        camera_id=camera_id,
        name=name,
        points2d=points2d,
        where=where,
    )


def _image_records(path: Path) -> Iterator[tuple[int, list[str], list[str]]]:
    """``(line number, fields, points)`` of each image of images.txt: its 10 fields (the name
    stripped) and the values of the POINTS2D line after it, checked to be triples."""
    lines = numbered_lines(path)
    i = 0
    while i < len(lines):
        n, line = lines[i]
        i += 1
        if not _is_data(line):
            continue
        fields = line.split(maxsplit=9)
        if len(fields) < 10:
            raise FormatError(
                path,
                "expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got "
                f"{len(fields)} fields",
                n,
            )
        fields[9] = fields[9].strip()
        if i >= len(lines):
            raise FormatError(path, "the image has no POINTS2D line after it (file cut short?)", n)
        points = lines[i][1].split()
        i += 1
        if len(points) % 3:
            raise FormatError(
                path,
                f"POINTS2D of image {fields[0]}: expected triples 'X Y POINT3D_ID', got "
                f"{len(points)} values",
                n + 1,
            )
        yield n, fields, points


def _read_images_text(path: Path) -> list[ColmapImage]:
    images = []
    for n, fields, points in _image_records(path):
        try:
            images.append(
                _image(
                    _int(fields[0], "IMAGE_ID"),
                    tuple(finite_number(v, "quaternion value") for v in fields[1:5]),
                    tuple(finite_number(v, "translation value") for v in fields[5:8]),
                    _int(fields[8], "CAMERA_ID"),
                    fields[9],
                    len(points) // 3,
                    f"line {n}",
                )
            )
        except ValueError as err:
            if isinstance(err, FormatError):
                raise
            raise FormatError(path, str(err), n) from None
    return images


def _read_points3d_text(path: Path) -> np.ndarray:
    xyz = []
    for n, fields in _text_records(path, "POINT3D_ID X Y Z R G B ERROR TRACK..."):
        if (len(fields) - 8) % 2:
            raise FormatError(
                path,
                "expected 'POINT3D_ID X Y Z R G B ERROR' and (IMAGE_ID, POINT2D_IDX) pairs, got "
                f"{len(fields)} fields",
                n,
            )
        try:
            _int(fields[0], "POINT3D_ID")
            xyz.append([finite_number(v, "coordinate") for v in fields[1:4]])
            for v in fields[4:7]:
                if not 0 <= _int(v, "colour") <= 255:
                    raise ValueError(f"colour {v} is not in 0-255")
            finite_number(fields[7], "ERROR")
            for v in fields[8:]:
                _int(v, "track value")
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
    return np.array(xyz, dtype=np.float64).reshape(-1, 3)


# ------------------------------------------------------------------------- binary files


class _Records:
    """Reads a binary file's records in order; errors name the record and its byte offset."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.data = path.read_bytes()
        except OSError as err:
            raise FormatError(path, f"cannot read: {err.strerror or err}") from None
        self.offset = 0
        self.record = -1
        self.record_offset = 0

    def where(self) -> str:
        return f"record {self.record} (byte {self.record_offset})"

    def error(self, problem: str) -> FormatError:
        return FormatError(self.path, f"{self.where()}: {problem}")

    def take(self, fmt: str) -> tuple[Any, ...]:
        size = struct.calcsize(fmt)
        if self.offset + size > len(self.data):
            left = len(self.data) - self.offset
            what = self.where() if self.record >= 0 else "header"
            raise FormatError(
                self.path,
                f"{what}: truncated at byte {self.offset}: needs {size} more bytes, {left} left",
            )
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += size
        return values

    def skip(self, size: int) -> None:
        if self.offset + size > len(self.data):
            raise self.error(
                f"truncated at byte {self.offset}: needs {size} more bytes, "
                f"{len(self.data) - self.offset} left"
            )
        self.offset += size

    def name(self) -> str:
        end = self.data.find(b"\0", self.offset)
        if end < 0:
            raise self.error(f"the image name starting at byte {self.offset} has no final \\0")
        raw = self.data[self.offset : end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self.error(f"the image name {raw!r} is not UTF-8") from None

    def records(self) -> Iterator[int]:
        (count,) = self.take("<Q")
        for k in range(count):
            self.record, self.record_offset = k, self.offset
            yield k
        if self.offset != len(self.data):
            raise FormatError(
                self.path,
                f"byte {self.offset}: {len(self.data) - self.offset} bytes after the last of "
                f"the {count} records the header announces",
            )


def _read_cameras_binary(path: Path) -> list[ColmapCamera]:
    r = _Records(path)
    cameras = []
    for _ in r.records():
        camera_id, model_id, width, height = r.take("<iiQQ")
        if model_id not in _MODEL_NAMES:
            spherical = {v: k for k, v in _UNSUPPORTED.items()}
            model = spherical.get(model_id, f"with id {model_id}")
            raise r.error(
                f"camera {camera_id}: unsupported camera model {model} (known ids 0-"
                f"{max(_MODEL_NAMES)}: perspective cameras)"
            )
        model = _MODEL_NAMES[model_id]
        params = r.take(f"<{len(CAMERA_MODELS[model][1])}d")
        try:
            cameras.append(_camera(camera_id, model, width, height, params, r.where()))
        except ValueError as err:
            raise r.error(str(err)) from None
    return cameras


def _read_images_binary(path: Path) -> list[ColmapImage]:
    r = _Records(path)
    images = []
    for _ in r.records():
        image_id, qw, qx, qy, qz, tx, ty, tz, camera_id = r.take("<i7di")
        name = r.name()
        (points2d,) = r.take("<Q")
        r.skip(24 * points2d)
        try:
            images.append(
                _image(
                    image_id, (qw, qx, qy, qz), (tx, ty, tz), camera_id, name, points2d, r.where()
                )
            )
        except ValueError as err:
            raise r.error(str(err)) from None
    return images


def _read_points3d_binary(path: Path) -> np.ndarray:
    r = _Records(path)
    xyz = []
    for _ in r.records():
        _, x, y, z, _, _, _, _, track = r.take("<Q3d3BdQ")
        if not all(math.isfinite(v) for v in (x, y, z)):
            raise r.error(f"point coordinates {[x, y, z]} are not finite")
        r.skip(8 * track)
        xyz.append((x, y, z))
    return np.array(xyz, dtype=np.float64).reshape(-1, 3)


# ------------------------------------------------------------------------------- public


def _format_of(path: Path) -> ModelFormat:
    if path.suffix == ".bin":
        return "binary"
    if path.suffix == ".txt":
        return "text"
    raise FormatError(path, "expected a .txt or .bin COLMAP model file")


def _unique(items: list[Any], key: str, path: Path, what: str) -> None:
    seen: dict[object, str] = {}
    for item in items:
        k = getattr(item, key)
        if k in seen:
            raise FormatError(path, f"{item.where}: duplicate {what} {k!r} (also at {seen[k]})")
        seen[k] = item.where


def read_cameras(path: str | os.PathLike) -> dict[int, ColmapCamera]:
    """``cameras.txt`` or ``cameras.bin``: the cameras by id."""
    path = Path(path)
    reader = _read_cameras_binary if _format_of(path) == "binary" else _read_cameras_text
    cameras = reader(path)
    _unique(cameras, "camera_id", path, "camera id")
    return {c.camera_id: c for c in cameras}


def read_images(path: str | os.PathLike) -> list[ColmapImage]:
    """``images.txt`` or ``images.bin``: the registered images in file order.

    Image ids and names must be unique; quaternions unit (not renormalized here).
    """
    path = Path(path)
    reader = _read_images_binary if _format_of(path) == "binary" else _read_images_text
    images = reader(path)
    _unique(images, "image_id", path, "image id")
    _unique(images, "name", path, "image name")
    return images


def read_points3d(path: str | os.PathLike) -> np.ndarray:
    """``points3D.txt`` or ``points3D.bin``: the points' world coordinates ``(N, 3)`` float64."""
    path = Path(path)
    return (_read_points3d_binary if _format_of(path) == "binary" else _read_points3d_text)(path)


def read_colmap_model(
    folder: str | os.PathLike, *, format: ModelFormat | None = None
) -> ColmapModel:
    """The model in ``folder`` (COLMAP's ``sparse/0``): binary when ``cameras.bin`` and
    ``images.bin`` are there, else text; ``format`` chooses when both are.

    Every image's camera must be in the cameras file. ``points3D`` is read when present.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(folder, "COLMAP model folder does not exist")
    have = {
        fmt: (folder / f"cameras{ext}").is_file() and (folder / f"images{ext}").is_file()
        for fmt, ext in (("binary", ".bin"), ("text", ".txt"))
    }
    if format is None:
        format = "binary" if have["binary"] else "text"
    elif format not in have:
        raise ValueError(f"format: expected 'text' or 'binary', got {format!r}")
    ext = ".bin" if format == "binary" else ".txt"
    if not have[format]:
        missing = [
            f"{k}{ext}" for k in ("cameras", "images") if not (folder / f"{k}{ext}").is_file()
        ]
        raise FormatError(
            folder,
            f"not a COLMAP {format} model: no {' or '.join(missing)} (a model folder holds "
            "cameras, images and points3D as .bin or .txt files)",
        )
    cameras = read_cameras(folder / f"cameras{ext}")
    images = read_images(folder / f"images{ext}")
    for im in images:
        if im.camera_id not in cameras:
            raise FormatError(
                folder / f"images{ext}",
                f"{im.where}: image {im.name!r} uses camera {im.camera_id}, which is not in "
                f"cameras{ext}",
            )
    points_file = folder / f"points3D{ext}"
    points = read_points3d(points_file) if points_file.is_file() else None
    return ColmapModel(folder, format, cameras, images, points)
