"""From a capture's posed frames to a scene on disk in the 7-Scenes layout.

What is written at ``OUT/NAME`` (read by ``open_scene("7scenes", OUT, NAME)``, so ``geoloc
inspect``, ``train``, ``eval`` and ``localize`` take it unchanged):

- ``seq-XX/frame-XXXXXX.color.png``: the images, frames numbered from 0 in each sequence. A PNG
  source is copied byte for byte; any other format (JPEG from phones and COLMAP projects) is
  decoded and written as PNG, which keeps the decoded pixels exactly (no second lossy
  compression). With ``shorter_side`` (32 up to the images' own shorter side: an import never
  enlarges) every image is resized (area interpolation) so its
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
says and of one size across the scene), and ``OUT`` is proven writable. The scene is written
into a hidden staging folder beside it, ``OUT/.NAME.RANDOM.tmp``, and swapped into place at
the end (:func:`geoloc.io.atomic_directory`): a failed import leaves nothing behind (an ``OUT``
it created is removed again). The staging folder holds :data:`STAGING_OWNER` (``pid``,
``host``, ``started``) while it fills; one left by an import that was killed (its pid no longer
runs on this host) is removed by the next import of the same ``NAME``, with a warning. A
staging folder of another host, or without that file, is left alone: it cannot be told from
one in progress.

What may be replaced: an existing ``OUT/NAME`` only with ``overwrite``, and only when it is a
folder whose ``scene.json`` says ``geoloc import`` wrote it (a folder of anything else is
refused, never deleted). The scene may neither hold nor lie inside its sources
(:attr:`Capture.sources`: COLMAP's model and images folders, the folder of
``transforms.json``; the ``--scale-from`` file), so an import cannot overwrite what it reads.

Which function to use: :func:`build_scene`, with an :class:`ImportOptions` and a
:class:`Capture` from :mod:`~geoloc.data.importing.colmap` or
:mod:`~geoloc.data.importing.transforms`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import socket
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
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
from geoloc.data.importing.record import (
    GENERATOR,
    MODEL_UNITS,
    read_import_record,
    to_scene_frame,
)
from geoloc.data.importing.scale import scale_from_known_distances
from geoloc.data.importing.sfm import write_scene_sfm
from geoloc.geometry import gravity_alignment, identity_pose, mean_camera_up, pose_to_matrix
from geoloc.io import (
    FormatError,
    OutputError,
    atomic_directory,
    output_folder,
    write_json,
    write_text,
)
from geoloc.io.colmap_tracks import ColmapTracks

__all__ = [
    "GRAVITY_CHOICES",
    "STAGING_OWNER",
    "Capture",
    "ImportOptions",
    "ImportResult",
    "build_scene",
]

STAGING_OWNER = ".geoloc-import-staging.json"
"""The file in a staging folder that names the import filling it (``pid``, ``host``)."""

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
    allow_distortion: bool = False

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
    None when the source does not give them) and ``"distortion"`` (None for a pinhole camera,
    else its ``projection`` and non-zero ``coefficients``). ``source`` and ``conversion`` describe where the
    poses came from; ``left_out`` lists source images that have no pose, by reason.
    ``sources`` are the folders (and files) the capture was read from: the scene may neither
    hold nor lie inside them.
    """

    frames: list[CaptureFrame]
    poses: pp.LieTensor
    cameras: dict[str, dict[str, Any]]
    source: dict[str, Any]
    conversion: dict[str, Any]
    left_out: dict[str, list[str]] = field(default_factory=dict)
    sources: tuple[Path, ...] = ()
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


_UNDISTORT = {
    "colmap": "colmap image_undistorter --image_path IMAGES --input_path MODEL --output_path "
    "UNDISTORTED, then import UNDISTORTED/sparse with --images UNDISTORTED/images",
    "transforms": "undistort the images with OpenCV (cv2.undistort; cv2.fisheye.undistortImage "
    "for a fisheye) and write the new intrinsics without distortion",
}


def _check_distortion(capture: Capture, keys: list[str], o: ImportOptions) -> None:
    """Refuse the cameras with lens distortion, unless ``allow_distortion``."""
    if o.allow_distortion:
        return
    for key in keys:
        d = capture.cameras[key].get("distortion")
        if d is None:
            continue
        model = capture.cameras[key]["source"].get("model") or capture.cameras[key]["source"].get(
            "camera_model", "no camera_model"
        )
        what = ", ".join(f"{k} {v}" for k, v in d["coefficients"].items())
        if d["projection"] == "fisheye":
            what = "a fisheye projection" + (f", {what}" if what else "")
        kind = capture.source.get("kind", "")
        raise ValueError(
            f"{capture.source.get('model') or capture.source.get('file')}: camera {key} "
            f"({model}) has lens distortion ({what}), but a scene's images are pinhole: "
            f"undistort them first ({_UNDISTORT.get(kind, 'with OpenCV')}), or pass "
            "--allow-distortion to use the images as they are (scene.json records the "
            "distortion; training and the pinhole intrinsics then ignore it)"
        )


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


def _check_finite(obj: Any, source: object, where: str = "") -> None:
    """``ValueError`` naming the first value that is not a finite number: JSON has none."""
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(
            f"{source}: {obj} is not a finite number, and scene.json ({where}) holds only "
            "JSON numbers: fix the source"
        )
    items = (
        obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    )
    for key, value in items:
        _check_finite(value, source, f"{where}.{key}" if where else str(key))


def _within(path: Path, folder: Path) -> bool:
    return path == folder or path.is_relative_to(folder)


def _check_target(capture: Capture, o: ImportOptions, out: Path, name: str) -> None:
    """Refuse a scene folder that would hold or lie in the sources, or that may not be replaced."""
    target = out / name
    where = f"--out {out} --name {name}"
    resolved = target.resolve()
    sources = [*capture.sources, *([o.scale_from] if o.scale_from is not None else [])]
    for source in sources:
        src = source.resolve()
        if _within(src, resolved):
            raise OutputError(
                f"{where}: the scene {target} would hold the import's source {source}: write "
                "the scene elsewhere"
            )
        if src.is_dir() and _within(resolved, src):
            raise OutputError(
                f"{where}: the scene {target} would lie inside the import's source folder "
                f"{source}: write the scene elsewhere"
            )
    if not (target.exists() or target.is_symlink()):
        return
    if target.is_symlink() or not target.is_dir():
        kind = "a symbolic link" if target.is_symlink() else "not a folder"
        raise OutputError(f"{where}: {target} exists and is {kind}; it is not replaced")
    if not o.overwrite:
        raise ValueError(f"{target}: already exists (pass --overwrite to replace it)")
    if read_import_record(target) is None:
        raise OutputError(
            f"{where}: {target} is not a scene geoloc import wrote (no scene.json with "
            f'"generator": "{GENERATOR}"); --overwrite replaces only such scenes: remove it '
            "yourself or choose another --name"
        )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _remove_stale_staging(out: Path, name: str) -> None:
    """Delete the staging folders of ``OUT/NAME`` left by imports killed on this host."""
    pattern = re.compile(rf"\.{re.escape(name)}\.[0-9a-f]{{12}}\.tmp")
    host = socket.gethostname()
    for folder in sorted(out.iterdir()):
        if not (pattern.fullmatch(folder.name) and folder.is_dir() and not folder.is_symlink()):
            continue
        try:
            owner = json.loads((folder / STAGING_OWNER).read_text(encoding="utf-8"))
            pid, owner_host = int(owner["pid"]), str(owner["host"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # no owner recorded: it cannot be told from an import in progress
        if owner_host != host or _alive(pid):
            continue
        shutil.rmtree(folder)
        warnings.warn(
            f"removed the staging folder {folder} of an import that was killed (pid {pid} on "
            f"{host}, started {owner.get('started', '?')})",
            stacklevel=3,
        )


def _write_owner(staging: Path) -> None:
    write_json(
        staging / STAGING_OWNER,
        {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        },
    )


def build_scene(
    capture: Capture, out: str | Path, name: str, options: ImportOptions | None = None
) -> ImportResult:
    """Write ``capture`` as the scene ``out/name`` (see the module doc); returns its summary."""
    o = options or ImportOptions()
    _check_options(o)
    if not name or Path(name).name != name or name in (".", ".."):
        raise ValueError(f"--name: expected a folder name, got {name!r}")
    out = Path(out)
    _check_target(capture, o, out, name)
    with output_folder(out, "--out"):
        return _build(capture, out, name, o)


def _build(capture: Capture, out: Path, name: str, o: ImportOptions) -> ImportResult:
    target = out / name
    _remove_stale_staging(out, name)
    scale, scale_record, rotation, up = _world(capture, o)
    poses = to_scene_frame(capture.poses, 1.0 if scale is None else scale, rotation)
    splits = _splits(capture, o)
    kept = splits.sequences
    used_cameras = sorted({f.camera for s in kept for f in s.frames})
    _check_distortion(capture, used_cameras, o)
    source_size = _check_images(kept)
    if o.shorter_side is not None and o.shorter_side > min(source_size):
        raise ValueError(
            f"--shorter-side {o.shorter_side}: above the images' shorter side, "
            f"{min(source_size)} pixels ({source_size[0]}x{source_size[1]}); an import "
            "only shrinks images"
        )
    size = source_size if o.shorter_side is None else short_side_size(*source_size, o.shorter_side)
    resize = None if size == source_size else size
    numbered = [(f"seq-{k:02d}", k, s) for k, s in enumerate(kept, start=1)]
    left_out = _left_out(capture, splits, o.min_frames)
    unit = "m" if scale is not None else MODEL_UNITS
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
    _check_finite(record, capture.source.get("model") or capture.source.get("file"))
    try:
        with atomic_directory(target) as tmp:
            _write_owner(tmp)
            _write_frames(tmp, numbered, pose_to_matrix(poses).tolist(), resize, o.workers)
            _write_split_files(tmp, numbered)
            if capture.sfm is not None:
                record["sfm"] = write_scene_sfm(
                    tmp, capture.sfm, numbered, scale or 1.0, rotation, source_size, size
                )
            write_json(tmp / "scene.json", record)
            (tmp / STAGING_OWNER).unlink()
    except OSError as err:  # a full disk or a folder that turned read-only: nothing is kept
        reason = err.strerror or str(err)
        raise OutputError(f"--out {out}: writing the scene {name} failed ({reason})") from err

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
