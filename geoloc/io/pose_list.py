"""Image-name pose lists: ``name qw qx qy qz tx ty tz [extra columns]``, world-to-camera.

The format hloc writes for its localization results and that pseudo-ground-truth releases use
(the same pose as COLMAP's ``images.txt``): per line an image name (no spaces), then the
world-to-camera rotation as a quaternion, **w first**, and translation, ``x_c = R(q) x_w + t``.
Columns after the eighth (a focal length, an inlier count) are ignored. ``#`` starts a comment
line; blank lines are skipped.

Conventions: :func:`read_pose_list` returns geoloc's camera-to-world poses
(:func:`geoloc.geometry.pose_from_world_to_camera`: rotation ``R^T``, translation the camera
centre ``-R^T t``). Every value must be finite and the quaternion unit within
:data:`geoloc.geometry.UNIT_QUATERNION_ATOL` (it is then normalized). A repeated name is an
error naming both lines, and so is a file without poses; every problem raises
:class:`~geoloc.io.FormatError` ``"PATH: line N: problem"``.

Which function to use: :func:`read_pose_list`; :func:`looks_like_pose_list` tells such a file
from a TUM trajectory by its first pose line.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pypose as pp
import torch

from geoloc.geometry import UNIT_QUATERNION_ATOL, pose_from_world_to_camera
from geoloc.io.errors import FormatError
from geoloc.io.text import finite_number, numbered_lines

__all__ = ["looks_like_pose_list", "read_pose_list"]

_FIELDS = "name qw qx qy qz tx ty tz"


def _lines(path: Path) -> list[tuple[int, list[str]]]:
    out = []
    for n, line in numbered_lines(path):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            out.append((n, stripped.split()))
    return out


def looks_like_pose_list(path: str | os.PathLike) -> bool:
    """Whether the first pose line starts with a name rather than a number (a TUM stamp)."""
    lines = _lines(Path(path))
    if not lines:
        return False
    try:
        float(lines[0][1][0])
    except ValueError:
        return True
    return False


def read_pose_list(path: str | os.PathLike) -> tuple[list[str], pp.LieTensor]:
    """``(names, poses)``: the names in file order and their camera-to-world SE3 float64 ``(M,)``."""
    path = Path(path)
    names: list[str] = []
    rows: list[list[float]] = []
    seen: dict[str, int] = {}
    for n, fields in _lines(path):
        if len(fields) < 8:
            raise FormatError(
                path, f"expected '{_FIELDS} [extra columns]', got {len(fields)} fields", n
            )
        name = fields[0]
        try:
            values = [finite_number(v, "value") for v in fields[1:8]]
        except ValueError as err:
            raise FormatError(path, f"image {name}: {err}", n) from None
        norm = math.sqrt(sum(v * v for v in values[:4]))
        if abs(norm - 1) > UNIT_QUATERNION_ATOL:
            raise FormatError(
                path,
                f"image {name}: qw qx qy qz {fields[1:5]} is not a unit quaternion (norm "
                f"{norm:.9g}, off 1 by more than {UNIT_QUATERNION_ATOL:g})",
                n,
            )
        if name in seen:
            raise FormatError(
                path, f"duplicate image name {name} (the same as line {seen[name]})", n
            )
        seen[name] = n
        names.append(name)
        rows.append(values)
    if not rows:
        raise FormatError(path, f"no poses (expected lines '{_FIELDS}')")
    x = torch.tensor(rows, dtype=torch.float64)
    return names, pose_from_world_to_camera(x[:, :4], x[:, 4:])
