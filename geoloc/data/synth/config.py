"""The options of a synthetic scene, checked once, and the camera intrinsics they imply.

Every hard case of the paper has a switch and a strength in ``[0, 1]``; a case that is
switched off behaves exactly as strength 0 (the geometry stays, only the ambiguity goes), so
an experiment can compare "on" and "off" on the same room and the same camera paths.

Intrinsics follow 7-Scenes scaled to the image width: ``fx = fy = 585 * W / 640``,
``cx = W / 2``, ``cy = H / 2``; pixel ``(u, v)`` (integer column, row) has its centre at
``(u, v)``, the OpenCV convention, so a camera-frame point ``X`` lands at
``u = fx X_x / X_z + cx``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import TypeGuard

import numpy as np

__all__ = ["SynthConfig", "intrinsics_matrix"]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines a synthetic scene; the same config gives the same bytes.

    Counts: ``train_seqs`` / ``test_seqs`` / ``val_seqs`` sequences of ``frames`` frames each.
    Motion per frame: at most ``step_m`` metres and ``turn_deg`` degrees of yaw along the
    planned path, plus a handheld shake of about ``jitter_m`` / ``jitter_deg``.
    Hard cases (``*_strength`` in ``[0, 1]``):

    - ``textureless``: the near wall (z = 0), the ceiling and a floor strip along it
      fade to one flat colour (1 = perfectly flat).
    - ``repetitive``: the brick wall (x = 0) and the staircase (x = 8) become perfectly periodic
      (1 = every brick and every step identical; 0 = each one has its own colour).
    - ``lookalike``: the two alcoves in the far wall (z = 6) get the same textures (1 = identical,
      so a view into either one renders the same image); each sequence looks into each
      alcove for ``lookalike_dwell`` frames after approaching it on a different path,
      turning in and out ``glance_speed`` times faster than elsewhere (the ambiguous run
      is then about ``lookalike_dwell + 7`` frames at speed 2, ``+ 4`` at speed 3).

    Path plans (:mod:`geoloc.data.synth.paths`): every sequence is a *tour* of the room's
    points of interest with one glance into each alcove per round, except the last
    ``train_walks`` / ``test_walks`` / ``val_walks`` sequences of each split, which are
    *look-alike walks*: they stay by the far wall and glance into the alcoves again and again,
    so that ambiguous views are a large share of the sequence, not a few percent.

    ``depth_max_m``: depths beyond it are written as invalid (65535), like a sensor's range;
    ``None`` keeps every pixel valid (the room is closed, every ray hits a surface).
    ``texel_m``: texture resolution on the surfaces. ``png_compression``: zlib level 0-9.
    """

    name: str = "synth"
    seed: int = 0
    size: tuple[int, int] = (160, 120)
    train_seqs: int = 4
    test_seqs: int = 2
    val_seqs: int = 1
    train_walks: int = 0
    test_walks: int = 0
    val_walks: int = 0
    frames: int = 400
    step_m: float = 0.03
    turn_deg: float = 2.5
    jitter_m: float = 0.01
    jitter_deg: float = 0.5
    textureless: bool = True
    textureless_strength: float = 1.0
    repetitive: bool = True
    repetitive_strength: float = 1.0
    lookalike: bool = True
    lookalike_strength: float = 1.0
    lookalike_dwell: int = 3
    glance_speed: float = 2.0
    depth_max_m: float | None = None
    texel_m: float = 0.02
    png_compression: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ValueError(
                f"name: {self.name!r} is not a plain folder name "
                "(letters, digits, '_', '-', '.'; not starting with '.' or '-')"
            )
        _check_int("seed", self.seed, 0)
        if (
            not isinstance(self.size, tuple)
            or len(self.size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) for s in self.size)
        ):
            raise ValueError(f"size: expected a (width, height) tuple of ints, got {self.size!r}")
        if min(self.size) < 8 or max(self.size) > 4096:
            raise ValueError(f"size: width and height must be in [8, 4096], got {self.size!r}")
        _check_int("train_seqs", self.train_seqs, 0)
        _check_int("test_seqs", self.test_seqs, 0)
        _check_int("val_seqs", self.val_seqs, 0)
        if self.train_seqs + self.test_seqs + self.val_seqs == 0:
            raise ValueError("train_seqs, test_seqs, val_seqs: at least one sequence is needed")
        if self.train_seqs + self.test_seqs + self.val_seqs > 99:
            raise ValueError("train_seqs + test_seqs + val_seqs: at most 99 (seq-XX folders)")
        for split in ("train", "test", "val"):
            walks, seqs = getattr(self, f"{split}_walks"), getattr(self, f"{split}_seqs")
            _check_int(f"{split}_walks", walks, 0)
            if walks > seqs:
                raise ValueError(
                    f"{split}_walks: {walks} look-alike walks but only {seqs} {split} sequences"
                )
        _check_int("frames", self.frames, 1)
        if self.frames > 999_999:
            raise ValueError(f"frames: at most 999999 per sequence, got {self.frames}")
        _check_int("lookalike_dwell", self.lookalike_dwell, 0)
        _check_int("png_compression", self.png_compression, 0)
        if self.png_compression > 9:
            raise ValueError(f"png_compression: expected 0..9, got {self.png_compression}")
        for field in ("step_m", "turn_deg", "texel_m", "glance_speed"):
            _check_positive(field, getattr(self, field))
        for field in ("jitter_m", "jitter_deg"):
            _check_positive(field, getattr(self, field), allow_zero=True)
        if self.texel_m > 0.5:
            raise ValueError(f"texel_m: at most 0.5 m, got {self.texel_m}")
        for case in ("textureless", "repetitive", "lookalike"):
            if not isinstance(getattr(self, case), bool):
                raise ValueError(f"{case}: expected a bool, got {getattr(self, case)!r}")
            strength = getattr(self, f"{case}_strength")
            if not _is_real(strength) or not 0.0 <= float(strength) <= 1.0:
                raise ValueError(f"{case}_strength: expected a number in [0, 1], got {strength!r}")
        if self.depth_max_m is not None:
            _check_positive("depth_max_m", self.depth_max_m)
            if self.depth_max_m > 65.534:
                raise ValueError(
                    f"depth_max_m: 16-bit millimetres reach 65.534 m, got {self.depth_max_m}"
                )

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    def plan(self, sequence: int) -> str:
        """``"tour"`` or ``"walk"``: the path plan of sequence number ``sequence`` (1-based;
        numbered train first, then test, then validation)."""
        first = 1
        for split in ("train", "test", "val"):
            seqs = getattr(self, f"{split}_seqs")
            if first <= sequence < first + seqs:
                walks = getattr(self, f"{split}_walks")
                return "walk" if sequence >= first + seqs - walks else "tour"
            first += seqs
        raise ValueError(f"sequence: expected 1..{first - 1}, got {sequence!r}")

    def effective(self, case: str) -> float:
        """The strength of hard case ``case`` actually applied (0 when switched off)."""
        if case not in ("textureless", "repetitive", "lookalike"):
            raise ValueError(f"case: expected textureless, repetitive or lookalike, got {case!r}")
        return float(getattr(self, f"{case}_strength")) if getattr(self, case) else 0.0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["size"] = list(self.size)
        return d


def intrinsics_matrix(size: tuple[int, int]) -> np.ndarray:
    """The 3x3 matrix ``K`` of 7-Scenes scaled to ``size = (W, H)`` (float64)."""
    width, height = size
    f = 585.0 * width / 640.0
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def _is_real(x: object) -> TypeGuard[int | float]:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_int(name: str, value: object, minimum: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")


def _check_positive(name: str, value: object, allow_zero: bool = False) -> None:
    ok = _is_real(value) and (float(value) >= 0 if allow_zero else float(value) > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: expected a finite number {bound}, got {value!r}")
