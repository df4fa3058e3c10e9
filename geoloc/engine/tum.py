"""TUM trajectory files: one line per frame, ``timestamp tx ty tz qx qy qz qw``.

Poses are camera-to-world, metres, quaternion ``x y z w`` (unit, ``w >= 0``). The timestamp
is the frame index for 7-Scenes and Cambridge (an integer) and the image timestamp in seconds
elsewhere (sequences keyed in integer microseconds are written as exact decimal seconds). Values carry 17 significant digits so that a float64
pose read back (by geoloc or by evo) is bit-identical to the one written.

Which function to use: :func:`write_tum` (atomic: temporary file, then rename), :func:`read_tum`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pypose as pp
import torch

from geoloc.geometry import pose_from_translation_quaternion, pose_to_translation_quaternion

__all__ = ["read_tum", "write_tum"]


def _stamp(s: float | int, unit: str) -> str:
    if unit == "us":  # integer microseconds -> seconds, exactly as decimal text
        sign, v = ("-" if s < 0 else ""), abs(int(s))
        return f"{sign}{v // 1_000_000}.{v % 1_000_000:06d}"
    return str(int(s)) if float(s).is_integer() else repr(float(s))


def write_tum(
    path: str | os.PathLike, stamps: torch.Tensor, poses: pp.LieTensor, stamp_unit: str = "frame"
) -> Path:
    """Write ``poses`` (SE3 ``(M,)``) with ``stamps`` (``(M,)``) to ``path``, atomically.

    ``stamp_unit="frame"`` writes stamps as they are (frame numbers); ``"us"`` (integer
    microseconds, as RobotCar and TUM-format sequences are keyed) writes seconds.
    """
    if stamp_unit not in ("frame", "us"):
        raise ValueError(f"stamp_unit: expected 'frame' or 'us', got {stamp_unit!r}")
    path = Path(path)
    t, q = pose_to_translation_quaternion(poses)
    t, q = t.detach().double().cpu(), q.detach().double().cpu()
    stamps = torch.as_tensor(stamps).flatten().cpu()
    if t.dim() != 2 or stamps.numel() != t.shape[0]:
        raise ValueError(
            f"{path}: need one stamp per pose, got {stamps.numel()} stamps for poses of "
            f"batch shape {tuple(t.shape[:-1])}"
        )
    lines = [
        " ".join(
            [_stamp(s.item(), stamp_unit), *(f"{v:.17g}" for v in [*ti.tolist(), *qi.tolist()])]
        )
        for s, ti, qi in zip(stamps, t, q, strict=True)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write("\n".join(lines) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_tum(path: str | os.PathLike) -> tuple[torch.Tensor, pp.LieTensor]:
    """``(stamps float64 (M,), poses SE3 float64 (M,))`` from a TUM file (``#`` lines skipped)."""
    path = Path(path)
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 8:
            raise ValueError(f"{path}:{n}: expected 8 fields, got {len(fields)}")
        try:
            rows.append([float(v) for v in fields])
        except ValueError as err:
            raise ValueError(f"{path}:{n}: {err}") from None
    if not rows:
        raise ValueError(f"{path}: no poses")
    x = torch.tensor(rows, dtype=torch.float64)
    return x[:, 0], pose_from_translation_quaternion(x[:, 1:4], x[:, 4:8], name=str(path))
