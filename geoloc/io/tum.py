"""TUM trajectory files: one pose per line, ``timestamp tx ty tz qx qy qz qw``.

One set of rules for every TUM file geoloc reads or writes (a user's ``poses.txt``, RobotCar's
prepared ``poses.txt``, eval's ``predictions/`` and ``ground_truth/``):

- A pose line has exactly 8 whitespace-separated fields. ``#`` starts a comment, on a line of
  its own or after the fields; blank lines are skipped.
- Poses are camera-to-world: translation in metres, then the quaternion ``x y z w``. Every
  value must be finite. A quaternion must have unit norm within :data:`NORM_TOLERANCE`
  (``1e-3``: what a file written with four decimals, as TUM RGB-D's ground truth, is off by);
  one within it but off 1 by more than ``1e-12`` is normalized, a unit one is kept bit for
  bit, and any other (a norm of 2, a zero quaternion) is an error naming the line: it is not a
  rotation written with rounding but some other number.
- The timestamp is a decimal number, read exactly (never through a float) into an int64 key
  whose unit the caller names (``stamp_unit``, as :class:`geoloc.data.Sequence` keys frames):

  - ``"us"`` (RobotCar, TUM-format sequences): seconds, kept as integer microseconds. Digits
    below the microsecond are rounded to the nearest one (half to even), so that a stamp
    written through a float (evo writes ``1.305031102175303936e+09``) reads as the
    microsecond it stands for. Written with six decimals: ``1305031102.175304``.
  - ``"frame"`` (7-Scenes, Cambridge): a frame number, which must be a whole number. Written
    as an integer: ``17``.

  Two lines with the same key are an error naming both lines. Lines need not be in time
  order; poses come back in file order.
- Values are written with 17 significant digits and a unit quaternion with ``w >= 0``, so
  :func:`read_tum` returns exactly the stamps and numbers :func:`write_tum` wrote, and a file
  geoloc wrote, read and written again, is the same file. evo reads these files.
- The file is UTF-8 (:func:`~geoloc.io.read_text_utf8`). Every problem in a file raises
  :class:`~geoloc.io.FormatError` ``"PATH: line N: problem"``; so does a file without any pose.

Integer microseconds rather than float seconds: a data set's images are matched to its pose
lines by exact equality of the two keys, which float seconds (about 0.2 microseconds apart at
today's UNIX times) cannot promise, and stamps written back are then exactly the ones read.

Which function to use: :func:`read_tum`, :func:`write_tum` (atomic); :func:`parse_stamp` and
:func:`format_stamp` for a stamp alone (an image named by its timestamp).
"""

from __future__ import annotations

import math
import os
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Literal

import pypose as pp
import torch

from geoloc.geometry._validate import pose_data
from geoloc.geometry.quaternion import quaternion_canonical, quaternion_normalize
from geoloc.io.atomic import write_text
from geoloc.io.errors import FormatError
from geoloc.io.text import finite_number, read_text_utf8

__all__ = [
    "NORM_TOLERANCE",
    "UNIT_TOLERANCE",
    "StampUnit",
    "check_quaternion_norm",
    "format_stamp",
    "parse_stamp",
    "read_tum",
    "write_tum",
]

StampUnit = Literal["frame", "us"]

UNIT_TOLERANCE = 1e-12
"""A quaternion whose norm is within this of 1 is kept as it is, on reading and on writing."""

NORM_TOLERANCE = 1e-3
"""A quaternion read from a file must have a norm within this of 1 (it is then normalized)."""

_FIELDS = "timestamp tx ty tz qx qy qz qw"
_INTEGER_DTYPES = (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8)


def _check_unit(stamp_unit: str) -> None:
    if stamp_unit not in ("frame", "us"):
        raise ValueError(f"stamp_unit: expected 'frame' or 'us', got {stamp_unit!r}")


def parse_stamp(text: str, stamp_unit: StampUnit) -> int:
    """The int64 key of a timestamp's text (see the module rules); ``ValueError`` if it has none."""
    _check_unit(stamp_unit)
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise ValueError(f"timestamp {text!r} is not a number") from None
    if not value.is_finite():
        raise ValueError(f"timestamp {text!r} is not finite")
    if stamp_unit == "us":
        key = value.scaleb(6).to_integral_value(rounding=ROUND_HALF_EVEN)
    else:
        key = value.to_integral_value()
        if key != value:
            raise ValueError(f"timestamp {text!r} is not a whole frame number")
    if abs(key) >= 2**63:
        raise ValueError(f"timestamp {text!r} is out of range")
    return int(key)


def format_stamp(key: int, stamp_unit: StampUnit) -> str:
    """The text of a key: a frame number as an integer, microseconds as exact seconds."""
    _check_unit(stamp_unit)
    if stamp_unit == "frame":
        return str(key)
    sign, v = ("-" if key < 0 else ""), abs(key)
    return f"{sign}{v // 1_000_000}.{v % 1_000_000:06d}"


def _unit(q: torch.Tensor) -> torch.Tensor:
    norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where((norm - 1).abs() <= UNIT_TOLERANCE, q, quaternion_normalize(q))


def check_quaternion_norm(q: list[float] | tuple[float, ...]) -> None:
    """``ValueError`` unless the quaternion ``q`` (any order) has norm ``1 +- NORM_TOLERANCE``."""
    norm = math.hypot(*q)
    if not abs(norm - 1) <= NORM_TOLERANCE:
        raise ValueError(
            f"the quaternion's norm is {norm:g}, not 1 (tolerance {NORM_TOLERANCE:g}); "
            "it is not a rotation"
        )


def read_tum(
    path: str | os.PathLike, *, stamp_unit: StampUnit
) -> tuple[torch.Tensor, pp.LieTensor]:
    """``(stamps int64 (M,), poses SE3 float64 (M,))`` in file order; ``FormatError`` if bad."""
    _check_unit(stamp_unit)
    path = Path(path)
    text = read_text_utf8(path)
    stamps: list[int] = []
    rows: list[list[float]] = []
    seen: dict[int, int] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != 8:
            raise FormatError(path, f"expected 8 fields '{_FIELDS}', got {len(fields)}", n)
        try:
            stamp = parse_stamp(fields[0], stamp_unit)
            values = [finite_number(v, "value") for v in fields[1:]]
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
        if stamp in seen:
            raise FormatError(
                path, f"duplicate timestamp {fields[0]} (the same as line {seen[stamp]})", n
            )
        if math.hypot(*values[3:]) < 1e-8:
            raise FormatError(path, "the quaternion has (near) zero norm", n)
        try:
            check_quaternion_norm(values[3:])
        except ValueError as err:
            raise FormatError(path, str(err), n) from None
        seen[stamp] = n
        stamps.append(stamp)
        rows.append(values)
    if not rows:
        raise FormatError(path, "no poses")
    x = torch.tensor(rows, dtype=torch.float64)
    poses = pp.SE3(torch.cat([x[:, :3], _unit(x[:, 3:])], dim=-1))
    return torch.tensor(stamps, dtype=torch.int64), poses


def write_tum(
    path: str | os.PathLike,
    stamps: torch.Tensor,
    poses: pp.LieTensor,
    *,
    stamp_unit: StampUnit,
    header: str | None = None,
) -> Path:
    """Write integer ``stamps`` ``(M,)`` and SE3 ``poses`` ``(M,)`` to ``path`` atomically.

    ``header`` (optional) is written first as ``#`` comment lines. Poses that are not finite
    and repeated stamps are refused (``ValueError``): this module would not read them back.
    """
    _check_unit(stamp_unit)
    path = Path(path)
    x = pose_data(poses, "poses").detach().to("cpu", torch.float64)
    stamps = torch.as_tensor(stamps).detach().cpu()
    if x.dim() != 2 or stamps.shape != x.shape[:1]:
        raise ValueError(
            f"{path}: need one stamp per pose, got {stamps.numel()} stamps for poses of "
            f"batch shape {tuple(x.shape[:-1])}"
        )
    if stamps.dtype not in _INTEGER_DTYPES:
        raise ValueError(f"{path}: stamps must be integers ({stamp_unit}), got {stamps.dtype}")
    x = torch.cat([x[:, :3], quaternion_canonical(_unit(x[:, 3:]))], dim=-1)
    bad = ~torch.isfinite(x).all(dim=-1)
    if bool(bad.any()):
        raise ValueError(
            f"{path}: {int(bad.sum())} pose(s) are not finite, the first at index "
            f"{int(bad.nonzero()[0])}"
        )
    keys = stamps.tolist()
    seen: set[int] = set()
    for k in keys:
        if k in seen:
            raise ValueError(f"{path}: stamp {k} occurs more than once")
        seen.add(k)
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    lines += [
        " ".join([format_stamp(k, stamp_unit), *(f"{v:.17g}" for v in row)])
        for k, row in zip(keys, x.tolist(), strict=True)
    ]
    return write_text(path, "\n".join(lines) + "\n")
