"""Writing a synthetic scene in the exact 7-Scenes on-disk format.

Layout of ``DIR/NAME`` (what the 7-Scenes loader reads):

- ``seq-XX/frame-XXXXXX.color.png``: 8-bit RGB PNG;
- ``seq-XX/frame-XXXXXX.depth.png``: 16-bit PNG, z-depth in millimetres, 65535 = invalid
  (only beyond ``depth_max_m`` when it is set: the room is closed, so every ray hits);
- ``seq-XX/frame-XXXXXX.pose.txt``: the 4x4 camera-to-world matrix, metres, in the file
  world frame (:data:`~geoloc.data.synth.paths.FILE_FROM_SCENE`: y down), four lines of
  four numbers in 7-Scenes' scientific notation (``9.9935108e-001``, three exponent
  digits), each number followed by a tab;
- ``TrainSplit.txt`` / ``TestSplit.txt``: lines ``sequenceN`` (N without zero padding);
  sequences are numbered train first, then test, then validation;
- ``ValSplit.txt`` (only when there are validation sequences): the same, for sequences
  the loader's train/test splits leave out, for the engine's model selection;
- ``scene.json``: seed, options, intrinsics, frames, each sequence's path plan (``tour`` or
  ``walk``) and which frames of which sequences look into a look-alike alcove (at least
  ``LOOKALIKE_VIEW_FRACTION`` of the pixels).

The scene is written into a temporary folder beside the target and swapped into place at
the end (:func:`geoloc.io.atomic_directory`), so a failed or interrupted run leaves nothing
half-written behind.

Which function to use: :func:`synthesize_scene`; :func:`format_pose` for one pose file.
"""

from __future__ import annotations

import dataclasses
import json
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from geoloc._version import __version__
from geoloc.data.synth.config import SynthConfig, intrinsics_matrix
from geoloc.data.synth.paths import FILE_FROM_SCENE, camera_path
from geoloc.data.synth.render import Frame, Renderer
from geoloc.data.synth.scene import ALCOVE_CENTRES_X, alcove_point, build_scene
from geoloc.geometry import compose, pose_to_matrix, transform_points
from geoloc.io import atomic_directory

__all__ = [
    "DEPTH_INVALID",
    "LOOKALIKE_VIEW_FRACTION",
    "depth_to_png16",
    "format_pose",
    "synthesize_scene",
    "write_frame",
]

DEPTH_INVALID = 65535
_MAX_PENDING = 8  # frames rendered ahead of the writer thread
LOOKALIKE_VIEW_FRACTION = 0.95
"""A frame counts as a look-alike view when at least this fraction of it shows one alcove."""


def _sci(x: float) -> str:
    mantissa, exponent = f"{float(x) + 0.0:.7e}".split("e")  # + 0.0 turns -0.0 into 0.0
    return f"{mantissa}e{exponent[0]}{int(exponent[1:]):03d}"


def format_pose(T: np.ndarray) -> str:
    """The text of a 7-Scenes ``pose.txt`` for the 4x4 matrix ``T``."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"T: expected a finite 4x4 matrix, got shape {T.shape}")
    return "".join("".join(f"{_sci(x)}\t" for x in row) + "\n" for row in T)


def depth_to_png16(depth_m: np.ndarray, depth_max_m: float | None) -> np.ndarray:
    """Millimetres as uint16, ``DEPTH_INVALID`` beyond ``depth_max_m`` (or beyond 65.534 m)."""
    mm = np.rint(depth_m * 1000.0)
    limit = 65534.0 if depth_max_m is None else min(65534.0, depth_max_m * 1000.0)
    invalid = ~np.isfinite(mm) | (mm > limit) | (mm <= 0)
    mm[invalid] = DEPTH_INVALID
    return mm.astype(np.uint16)


def write_frame(
    seq_dir: Path, index: int, frame: Frame, T: np.ndarray, config: SynthConfig
) -> None:
    """Write frame ``index`` (colour, depth, pose) of a sequence folder."""
    stem = seq_dir / f"frame-{index:06d}"
    # The "sub" filter compresses these images about as well as adaptive filtering, 2x faster.
    png = [
        cv2.IMWRITE_PNG_COMPRESSION,
        config.png_compression,
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_SUB,
    ]
    for suffix, image in (
        ("color", frame.bgr),
        ("depth", depth_to_png16(frame.depth, config.depth_max_m)),
    ):
        path = f"{stem}.{suffix}.png"
        if not cv2.imwrite(path, image, png):
            raise OSError(f"{path}: OpenCV could not write the PNG")
    Path(f"{stem}.pose.txt").write_text(format_pose(T), encoding="ascii")


def _runs(flags: list[bool]) -> list[list[int]]:
    """``[first, last]`` (inclusive) of every run of True."""
    runs, start = [], None
    for i, flag in enumerate([*flags, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append([start, i - 1])
            start = None
    return runs


def _write_sequence(
    seq_dir: Path, number: int, renderer: Renderer, config: SynthConfig, pool: ThreadPoolExecutor
) -> dict[str, list[list[int]]]:
    seq_dir.mkdir()
    path = camera_path(config, number)
    matrices = pose_to_matrix(path).numpy()
    file_matrices = pose_to_matrix(compose(FILE_FROM_SCENE, path)).numpy()
    views: dict[str, list[bool]] = {name: [] for name in ALCOVE_CENTRES_X}
    pending: deque[Future] = deque()
    for index, (T, T_file) in enumerate(zip(matrices, file_matrices, strict=True)):
        frame = renderer.render(T[:3, :3], T[:3, 3])
        # PNG encoding releases the GIL: write on a second thread while the next frame renders.
        pending.append(pool.submit(write_frame, seq_dir, index, frame, T_file, config))
        if len(pending) > _MAX_PENDING:
            pending.popleft().result()
        for name, flags in views.items():
            flags.append(frame.group_fractions[f"alcove-{name}"] >= LOOKALIKE_VIEW_FRACTION)
    while pending:
        pending.popleft().result()
    return {name: _runs(flags) for name, flags in views.items()}


def _metadata(config: SynthConfig, splits: dict[str, list[int]], lookalike: dict) -> dict:
    K = intrinsics_matrix(config.size)
    passing = sorted(s for s, runs in lookalike.items() if any(runs.values()))
    return {
        "generator": "geoloc.data.synth",
        "geoloc_version": __version__,
        "format": "7scenes",
        "config": config.to_dict(),
        "hard_cases": {c: config.effective(c) for c in ("textureless", "repetitive", "lookalike")},
        "intrinsics": {
            "width": config.width,
            "height": config.height,
            "fx": K[0, 0],
            "fy": K[1, 1],
            "cx": K[0, 2],
            "cy": K[1, 2],
        },
        "depth": {"kind": "z-depth", "unit": "mm", "invalid": DEPTH_INVALID},
        "frames": {
            "world": "x, z horizontal, y down, metres, floor at y = 0, ceiling at y = -3",
            "camera": "x right, y down, z forward",
            "pose": "camera-to-world",
        },
        "splits": {k: [f"seq-{n:02d}" for n in v] for k, v in splits.items()},
        "plans": {f"seq-{n:02d}": config.plan(n) for v in splits.values() for n in v},
        "lookalike": {
            "places": {
                n: transform_points(
                    FILE_FROM_SCENE, torch.from_numpy(alcove_point(n, np.zeros(3)))
                ).tolist()
                for n in ALCOVE_CENTRES_X
            },
            "view_fraction": LOOKALIKE_VIEW_FRACTION,
            "sequences_passing": passing,
            "views": lookalike,
        },
    }


def synthesize_scene(
    out_dir: str | Path,
    config: SynthConfig | None = None,
    *,
    overwrite: bool = False,
    **options: Any,
) -> Path:
    """Render and write a synthetic scene at ``out_dir / name``; returns that path.

    ``options`` are :class:`SynthConfig` fields (``name``, ``seed``, ``size``, ...), applied
    on top of ``config``. An existing scene folder is a ``ValueError`` unless ``overwrite``.
    """
    try:
        config = dataclasses.replace(config or SynthConfig(), **options)
    except TypeError as err:
        raise ValueError(f"synthesize_scene: {err}") from None
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"{out_dir}: exists and is not a directory")
    target = out_dir / config.name
    if target.exists() and not overwrite:
        raise ValueError(f"{target}: already exists (pass overwrite=True / --overwrite)")
    with atomic_directory(target) as tmp:
        _write_scene(tmp, config)
    return target


def _write_scene(root: Path, config: SynthConfig) -> None:
    renderer = Renderer(build_scene(config), config.size, intrinsics_matrix(config.size))
    counts = {"train": config.train_seqs, "test": config.test_seqs, "val": config.val_seqs}
    splits, first = {}, 1
    for split, count in counts.items():
        splits[split] = list(range(first, first + count))
        first += count
    lookalike = {}
    with ThreadPoolExecutor(max_workers=1) as pool:
        for numbers in splits.values():
            for number in numbers:
                name = f"seq-{number:02d}"
                lookalike[name] = _write_sequence(root / name, number, renderer, config, pool)
    for split, file in (
        ("train", "TrainSplit.txt"),
        ("test", "TestSplit.txt"),
        ("val", "ValSplit.txt"),
    ):
        if split != "val" or splits[split]:
            text = "".join(f"sequence{n}\n" for n in splits[split])
            (root / file).write_text(text, encoding="ascii")
    meta = _metadata(config, splits, dict(sorted(lookalike.items())))
    (root / "scene.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
