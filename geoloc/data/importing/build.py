"""From a capture's posed frames to a scene on disk in the 7-Scenes layout.

What is written at ``OUT/NAME`` (read by ``open_scene("7scenes", OUT, NAME)``, so ``geoloc
inspect``, ``train``, ``eval`` and ``localize`` take it unchanged):

- ``seq-XX/frame-XXXXXX.color.png``: the images, frames numbered from 0 in each sequence. A PNG
  source is copied byte for byte; any other format (JPEG from phones and COLMAP projects) is
  decoded and written as PNG, which keeps the decoded pixels exactly (no second lossy
  compression). With ``shorter_side`` every image is resized (area interpolation) so its
  shorter side has that many pixels, and the intrinsics are scaled to match.
- ``seq-XX/frame-XXXXXX.pose.txt``: the 4x4 camera-to-world matrix, OpenCV camera (x right,
  y down, z forward), in the capture's world turned by ``--gravity`` and scaled to metres by
  ``--scale`` / ``--scale-from`` (else in model units); numbers written with 17 significant
  digits, so the float64 pose reads back exactly.
- ``TrainSplit.txt``, ``TestSplit.txt`` and, with validation sequences, ``ValSplit.txt``
  (lines ``sequenceN``); sequences are numbered in the order of the capture's groups.
- ``scene.json``: ``"generator": "geoloc import"``, the source (files, counts), the
  conversion (poses, camera, world rotation and scale, images), every option, the
  ``translation_unit`` (``"m"`` or ``"model units"``), the cameras' intrinsics, each
  sequence's split, source and frames' source names, and what was left out and why
  (:mod:`geoloc.data.importing.record` reads it back).
- ``sfm/``: for a capture with SfM structure (a COLMAP model with ``points3D``), its 3D points
  and each kept frame's 2D observations (:mod:`geoloc.data.importing.sfm`), which a scene map
  is built from.

Every image is checked before anything is written (present, complete, of the size the source
says and of one size across the scene). The scene is written into a temporary folder and
swapped into place at the end (:func:`geoloc.io.atomic_directory`): a failed import leaves
nothing behind, and an existing scene is replaced only with ``overwrite``.

Which function to use: :func:`build_scene`, with an :class:`ImportOptions` and a
:class:`Capture` from :mod:`~geoloc.data.importing.colmap` or
:mod:`~geoloc.data.importing.transforms`.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import pypose as pp
import torch

from geoloc._version import __version__
from geoloc.data.errors import DatasetError
from geoloc.data.images import check_image, read_image, short_side_size
from geoloc.data.importing.grouping import (
    CaptureFrame,
    Grouping,
    OutputSequence,
    Splits,
    group_frames,
    split_by_blocks,
    split_by_sequence,
)
from geoloc.data.importing.record import GENERATOR, MODEL_UNITS, to_scene_frame
from geoloc.data.importing.scale import scale_from_known_distances
from geoloc.data.importing.sfm import write_scene_sfm
from geoloc.geometry import gravity_alignment, identity_pose, mean_camera_up, pose_to_matrix
from geoloc.io import FormatError, atomic_directory, write_json, write_text
from geoloc.io.colmap_tracks import ColmapTracks

__all__ = ["GRAVITY_CHOICES", "Capture", "ImportOptions", "ImportResult", "build_scene"]

GRAVITY_CHOICES = ("none", "+x", "-x", "+y", "-y", "+z", "-z", "cameras")
"""``--gravity``: keep the source's world, name its up axis, or estimate up from the cameras."""

_AXES = {"x": 0, "y": 1, "z": 2}
_PNG_COMPRESSION = 1  # fast; PNG is lossless at every level


@dataclass(frozen=True)
class ImportOptions:
    """The options of ``geoloc import`` that every source shares (see docs/datasets.md)."""

    group: Grouping = "folder"
    max_gap: int | None = None
    split: Literal["sequences", "blocks"] = "sequences"
    test_seqs: tuple[str, ...] = ()
    val_seqs: tuple[str, ...] = ()
    test_fraction: float = 0.2
    block_size: int = 50
    min_frames: int = 7
    scale: float | None = None
    scale_from: Path | None = None
    gravity: str = "none"
    shorter_side: int | None = None
    workers: int = 2
    overwrite: bool = False

    def record(self) -> dict[str, Any]:
        """The options as JSON values."""
        out = dataclasses.asdict(self)
        out["test_seqs"], out["val_seqs"] = list(self.test_seqs), list(self.val_seqs)
        out["scale_from"] = None if self.scale_from is None else str(self.scale_from)
        return out


@dataclass(frozen=True)
class Capture:
    """Posed frames read from a source, before any import option is applied.

    ``poses`` are camera-to-world SE3 float64 ``(M,)`` with the OpenCV camera, in the source's
    world and units, indexed by :attr:`CaptureFrame.index`. ``cameras`` maps each frame's
    ``camera`` key to its record: ``"source"`` (the intrinsics as the source states them) and
    ``"pinhole"`` (``fx, fy, cx, cy`` with OpenCV pixel centres, for the source image size;
    None when the source does not give them). ``source`` and ``conversion`` describe where the
    poses came from; ``left_out`` lists source images that have no pose, by reason.
    """

    frames: list[CaptureFrame]
    poses: pp.LieTensor
    cameras: dict[str, dict[str, Any]]
    source: dict[str, Any]
    conversion: dict[str, Any]
    left_out: dict[str, list[str]] = field(default_factory=dict)
    sfm: ColmapTracks | None = None  # points and observations keyed by frame name; kept in sfm/


@dataclass(frozen=True)
class ImportResult:
    """Where the scene went and the summary the command prints (also in ``scene.json``)."""

    scene_dir: Path
    summary: dict[str, Any]


def _check_options(o: ImportOptions) -> None:
    if o.scale is not None and o.scale_from is not None:
        raise ValueError("--scale and --scale-from: give one of them, not both")
    if o.scale is not None and not (math.isfinite(o.scale) and o.scale > 0):
        raise ValueError(f"--scale: metres per model unit must be positive, got {o.scale}")
    if o.gravity not in GRAVITY_CHOICES:
        raise ValueError(
            f"--gravity: expected one of {', '.join(GRAVITY_CHOICES)}, got {o.gravity!r}"
        )
    if o.shorter_side is not None and o.shorter_side < 32:
        raise ValueError(f"--shorter-side: must be at least 32 pixels, got {o.shorter_side}")
    if o.min_frames < 1:
        raise ValueError(f"--min-frames: must be at least 1, got {o.min_frames}")
    if o.workers < 1:
        raise ValueError(f"--workers: must be at least 1, got {o.workers}")
    if o.split == "sequences" and not o.test_seqs:
        raise ValueError(
            "name the test sequences with --test-seqs, or split a single capture with "
            "--split blocks"
        )
    if o.split == "blocks" and (o.test_seqs or o.val_seqs):
        raise ValueError(
            "--split blocks chooses the test frames itself: drop --test-seqs/--val-seqs"
        )
    if o.split not in ("sequences", "blocks"):
        raise ValueError(f"--split: expected 'sequences' or 'blocks', got {o.split!r}")


def _world(
    capture: Capture, o: ImportOptions
) -> tuple[float | None, dict[str, Any] | None, pp.LieTensor, list[float] | None]:
    """``(scale, scale record, rotation G, up in source axes)`` of the import."""
    scale, scale_record = o.scale, None
    if o.scale_from is not None:
        centres = {f.name: capture.poses.tensor()[f.index, :3] for f in capture.frames}
        scale, scale_record = scale_from_known_distances(o.scale_from, centres)
    if o.gravity == "none":
        return scale, scale_record, identity_pose(dtype=torch.float64), None
    if o.gravity == "cameras":
        up = mean_camera_up(capture.poses)
    else:
        up = torch.zeros(3, dtype=torch.float64)
        up[_AXES[o.gravity[1]]] = 1.0 if o.gravity[0] == "+" else -1.0
    return scale, scale_record, gravity_alignment(up), up.tolist()


def _splits(capture: Capture, o: ImportOptions) -> Splits:
    groups = group_frames(capture.frames, o.group, o.max_gap)
    if o.split == "blocks":
        if o.block_size < o.min_frames:
            raise ValueError(
                f"--block-size {o.block_size} is shorter than --min-frames {o.min_frames}: "
                "every block would be left out"
            )
        splits = split_by_blocks(groups, o.test_fraction, o.block_size, min_frames=o.min_frames)
    else:
        splits = split_by_sequence(groups, o.test_seqs, o.val_seqs, min_frames=o.min_frames)
    for split in ("train", "test"):
        if not any(s.split == split for s in splits.sequences):
            short = ", ".join(f"{s.source} ({len(s.frames)} frames)" for s in splits.short)
            raise ValueError(
                f"the import has no {split} sequence"
                + (
                    f" of at least --min-frames {o.min_frames} frames (too short: {short})"
                    if short
                    else ""
                )
            )
    return splits


def _frame_error(f: CaptureFrame, problem: str) -> FormatError:
    return FormatError(f.source, f"{f.where}: image {f.name}: {problem}")


def _check_images(sequences: list[OutputSequence]) -> tuple[int, int]:
    """The common ``(width, height)`` of every image, after checking each (see module doc)."""
    first: tuple[CaptureFrame, tuple[int, int]] | None = None
    for seq in sequences:
        for f in seq.frames:
            try:
                size = check_image(f.image)
            except DatasetError as err:
                raise _frame_error(f, f"{err.path}: {err.problem}") from None
            if f.size is not None and size != tuple(f.size):
                raise _frame_error(
                    f,
                    f"{f.image} is {size[0]}x{size[1]} but its camera says {f.size[0]}x{f.size[1]} "
                    "(an images folder of another resolution?)",
                )
            if first is None:
                first = (f, size)
            elif size != first[1]:
                raise _frame_error(
                    f,
                    f"{f.image} is {size[0]}x{size[1]}, but {first[0].image} is "
                    f"{first[1][0]}x{first[1][1]}: a scene has one image size",
                )
    assert first is not None  # _splits guarantees frames
    return first[1]


def _write_image(src: Path, dst: Path, target: tuple[int, int] | None) -> None:
    if target is None and src.suffix.lower() == ".png":
        shutil.copyfile(src, dst)
        return
    rgb = read_image(src)
    if target is not None and (rgb.shape[1], rgb.shape[0]) != target:
        rgb = cv2.resize(rgb, target, interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(
        ".png",
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_PNG_COMPRESSION, _PNG_COMPRESSION],
    )
    if not ok:
        raise DatasetError(src, "could not encode the image as PNG")
    dst.write_bytes(data.tobytes())


def _pose_text(T: list[list[float]]) -> str:
    return "".join("".join(f"{v + 0.0:.17g}\t" for v in row) + "\n" for row in T)


def _scaled_pinhole(
    pinhole: dict[str, float] | None, source: tuple[int, int], written: tuple[int, int]
) -> dict[str, float] | None:
    if pinhole is None:
        return None
    sx, sy = written[0] / source[0], written[1] / source[1]
    return {
        "fx": pinhole["fx"] * sx,
        "fy": pinhole["fy"] * sy,
        "cx": (pinhole["cx"] + 0.5) * sx - 0.5,
        "cy": (pinhole["cy"] + 0.5) * sy - 0.5,
    }


def _names(frames: list[CaptureFrame]) -> list[str]:
    return [f.name for f in frames]


def _write_frames(
    tmp: Path,
    numbered: list[tuple[str, int, OutputSequence]],
    matrices: list[list[list[float]]],
    resize: tuple[int, int] | None,
    workers: int,
) -> None:
    """Every frame's ``.pose.txt`` and ``.color.png`` (images in ``workers`` threads)."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        jobs = []
        for folder, _, seq in numbered:
            (tmp / folder).mkdir()
            for i, f in enumerate(seq.frames):
                stem = tmp / folder / f"frame-{i:06d}"
                stem.with_name(f"{stem.name}.pose.txt").write_text(_pose_text(matrices[f.index]))
                color = stem.with_name(f"{stem.name}.color.png")
                jobs.append(pool.submit(_write_image, f.image, color, resize))
        for job in jobs:
            job.result()


def _write_split_files(tmp: Path, numbered: list[tuple[str, int, OutputSequence]]) -> None:
    for split, file in (
        ("train", "TrainSplit.txt"),
        ("test", "TestSplit.txt"),
        ("val", "ValSplit.txt"),
    ):
        lines = [f"sequence{k}\n" for _, k, s in numbered if s.split == split]
        if lines:
            write_text(tmp / file, "".join(lines))


def _left_out(capture: Capture, splits: Splits, min_frames: int) -> dict[str, Any]:
    left_out: dict[str, Any] = {
        reason: {"count": len(names), "names": names} for reason, names in capture.left_out.items()
    }
    if splits.short:
        left_out["short_sequences"] = {
            "count": sum(len(s.frames) for s in splits.short),
            "min_frames": min_frames,
            "sequences": [
                {"source": s.source, "split": s.split, "names": _names(s.frames)}
                for s in splits.short
            ],
        }
    return left_out


def _sequence_records(numbered: list[tuple[str, int, OutputSequence]]) -> dict[str, Any]:
    out = {}
    for folder, _, s in numbered:
        cams = [f.camera for f in s.frames]
        out[folder] = {
            "split": s.split,
            "source": s.source,
            "frames": len(s.frames),
            "camera": cams[0] if len(set(cams)) == 1 else cams,
            "source_names": _names(s.frames),
        }
    return out


def build_scene(
    capture: Capture, out: str | Path, name: str, options: ImportOptions | None = None
) -> ImportResult:
    """Write ``capture`` as the scene ``out/name`` (see the module doc); returns its summary."""
    o = options or ImportOptions()
    _check_options(o)
    if not name or Path(name).name != name or name in (".", ".."):
        raise ValueError(f"--name: expected a folder name, got {name!r}")
    target = Path(out) / name
    if target.exists() and not o.overwrite:
        raise ValueError(f"{target}: already exists (pass --overwrite to replace it)")

    scale, scale_record, rotation, up = _world(capture, o)
    poses = to_scene_frame(capture.poses, 1.0 if scale is None else scale, rotation)
    splits = _splits(capture, o)
    kept = splits.sequences
    source_size = _check_images(kept)
    size = source_size if o.shorter_side is None else short_side_size(*source_size, o.shorter_side)
    resize = None if size == source_size else size
    numbered = [(f"seq-{k:02d}", k, s) for k, s in enumerate(kept, start=1)]
    left_out = _left_out(capture, splits, o.min_frames)
    unit = "m" if scale is not None else MODEL_UNITS
    used_cameras = sorted({f.camera for s in kept for f in s.frames})
    record = {
        "generator": GENERATOR,
        "geoloc_version": __version__,
        "layout": "7-Scenes: open_scene('7scenes', ROOT, NAME)",
        "source": capture.source,
        "conversion": {
            **capture.conversion,
            "camera": "OpenCV: x right, y down, z forward; poses camera-to-world",
            "world": {
                "scale_m_per_unit": scale,
                "rotation": pose_to_matrix(rotation)[:3, :3].tolist(),
                "gravity": o.gravity,
                "up_in_source": up,
                "order": "translation scaled first, then the world rotated about the origin",
            },
            "images": (
                "PNG copied byte for byte, other formats decoded and written as PNG"
                if resize is None
                else f"decoded, resized from {source_size[0]}x{source_size[1]} to "
                f"{size[0]}x{size[1]} (area interpolation), written as PNG"
            ),
            "pose_files": "4x4 camera-to-world matrices, 17 significant digits",
        },
        "options": o.record(),
        "translation_unit": unit,
        "scale": scale_record,
        "image_size": {"width": size[0], "height": size[1]},
        "cameras": {
            key: {
                **capture.cameras[key],
                "pinhole": _scaled_pinhole(capture.cameras[key].get("pinhole"), source_size, size),
            }
            for key in used_cameras
        },
        "splits": {
            split: [folder for folder, _, s in numbered if s.split == split]
            for split in ("train", "test", "val")
        },
        "sequences": _sequence_records(numbered),
        "left_out": left_out,
    }
    with atomic_directory(target) as tmp:
        _write_frames(tmp, numbered, pose_to_matrix(poses).tolist(), resize, o.workers)
        _write_split_files(tmp, numbered)
        if capture.sfm is not None:
            record["sfm"] = write_scene_sfm(
                tmp, capture.sfm, numbered, scale or 1.0, rotation, source_size, size
            )
        write_json(tmp / "scene.json", record)

    frames = {
        split: sum(len(s.frames) for s in kept if s.split == split)
        for split in ("train", "test", "val")
    }
    if not frames["val"]:
        del frames["val"]
    summary = {
        "scene": str(target),
        "frames": frames,
        "sequences": {
            folder: {"split": s.split, "source": s.source, "frames": len(s.frames)}
            for folder, _, s in numbered
        },
        "left_out": {reason: v["count"] for reason, v in left_out.items()},
        "translation_unit": unit,
        "scale_m_per_unit": scale,
        "image_size": {"width": size[0], "height": size[1]},
    }
    return ImportResult(target, summary)
