"""``geoloc prepare robotcar``: demosaic, resize and cache RobotCar frames with INS ground truth.

For each traverse ``<root>/<date>/`` (see :mod:`geoloc.data.robotcar` for the files):

1. ``stereo.timestamps`` lists the frames; every listed raw image must exist and every raw
   image must be listed (a missing download chunk is an error naming the chunks).
2. ``gps/ins.csv`` rows with status ``INS_SOLUTION_GOOD`` are interpolated at each image
   timestamp: linear position, slerp rotation (:func:`geoloc.geometry.interpolation.interpolate_poses`).
   Frames before the first or after the last good row, or between two good rows more than
   ``max_gap_us`` apart (the INS runs at 50 Hz; a longer gap means bad rows were dropped
   there), get no ground truth: they are *reported* (``report.json``, the returned summary
   and the command's output), never silently dropped, and left out of the prepared traverse.
3. Each kept frame is demosaiced (GBRG, :mod:`geoloc.data.bayer`), resized so its shorter
   side is ``size`` (area interpolation; at most :data:`geoloc.data.framecache.MAX_SIZE`) and written as ``geoloc/centre_<size>/<ts>.png``
   atomically (:mod:`geoloc.io.atomic`).
4. ``geoloc/poses.txt`` (TUM format, :mod:`geoloc.io.tum`) and ``geoloc/report.json`` are
   written last.

It resumes: a cached frame that is complete and of the expected size is kept; one that is
truncated, undecodable or of the wrong size is redone.

Which function to use: :func:`prepare_robotcar`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import pypose as pp
import torch

from geoloc.data.bayer import demosaic
from geoloc.data.errors import DatasetError
from geoloc.data.framecache import check_size
from geoloc.data.images import check_image, read_raw_image, short_side_size
from geoloc.data.robotcar import prepared_dir, read_ins, read_stereo_timestamps
from geoloc.geometry.euler import pose_from_xyz_rpy
from geoloc.geometry.interpolation import interpolate_poses
from geoloc.io import remove_temporaries, write_bytes, write_json, write_tum

__all__ = ["prepare_robotcar"]

DEFAULT_MAX_GAP_US = 100_000


def _write_png_atomic(path: Path, rgb) -> None:
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise DatasetError(path, "could not encode the cached image")
    write_bytes(path, png.tobytes())


def _cached_ok(path: Path, expected: tuple[int, int] | None) -> bool | None:
    """True if complete (and of ``expected`` size when known), False if corrupt, None if absent."""
    if not path.exists():
        return None
    try:
        wh = check_image(path)
    except DatasetError:
        return False
    return expected is None or wh == expected


def _list_raw(raw_dir: Path, stamps: torch.Tensor, chunks: torch.Tensor, ts_file: Path) -> None:
    if not raw_dir.is_dir():
        raise DatasetError(raw_dir, "raw image folder does not exist")
    present = {int(p.stem) for p in raw_dir.iterdir() if p.suffix == ".png" and p.stem.isdigit()}
    listed = set(stamps.tolist())
    missing = [i for i, s in enumerate(stamps.tolist()) if s not in present]
    if missing:
        lost_chunks = sorted({int(chunks[i]) for i in missing})
        raise DatasetError(
            raw_dir / f"{int(stamps[missing[0]])}.png",
            f"image listed in {ts_file.name} is missing ({len(missing)} such frame(s), "
            f"from chunk(s) {lost_chunks}: download and extract those chunks)",
        )
    extra = sorted(present - listed)
    if extra:
        raise DatasetError(
            raw_dir / f"{extra[0]}.png",
            f"image not listed in {ts_file} ({len(extra)} such image(s))",
        )


def _ground_truth(
    date_dir: Path, stamps: torch.Tensor, max_gap_us: int
) -> tuple[torch.Tensor, torch.Tensor, list[dict[str, Any]], int]:
    """Kept mask, poses (float64 storage) of the kept frames, exclusions, dropped INS rows."""
    ins_file = date_dir / "gps" / "ins.csv"
    ins_stamps, ned, rpy, dropped = read_ins(ins_file)
    ins_poses = pose_from_xyz_rpy(ned, rpy, name=str(ins_file))
    first, last = int(ins_stamps[0]), int(ins_stamps[-1])
    inside = (stamps >= first) & (stamps <= last)
    gap = torch.zeros_like(stamps)
    if bool(inside.any()):
        lower = torch.searchsorted(ins_stamps, stamps[inside], right=True) - 1
        lower = lower.clamp(max=ins_stamps.numel() - 2)
        gap[inside] = ins_stamps[lower + 1] - ins_stamps[lower]
    in_gap = inside & (gap > max_gap_us)
    kept = inside & ~in_gap
    excluded = []
    for i in torch.nonzero(~kept).flatten().tolist():
        s = int(stamps[i])
        if not bool(inside[i]):
            reason = (
                f"outside the INS_SOLUTION_GOOD time range [{first}, {last}] of {ins_file.name}"
            )
        else:
            reason = f"in a {int(gap[i])} us gap between INS_SOLUTION_GOOD rows (max {max_gap_us})"
        excluded.append({"timestamp": s, "reason": reason})
    if not bool(kept.any()):
        raise DatasetError(
            ins_file, f"no image timestamp falls inside the good INS time range [{first}, {last}]"
        )
    poses = interpolate_poses(ins_stamps, ins_poses, stamps[kept])
    return kept, poses.tensor(), excluded, dropped


def _prepare_date(
    root: Path, date: str, size: int, workers: int, max_gap_us: int
) -> dict[str, Any]:
    date_dir = root / date
    if not date_dir.is_dir():
        raise DatasetError(date_dir, "traverse folder does not exist")
    ts_file = date_dir / "stereo.timestamps"
    stamps, chunks = read_stereo_timestamps(ts_file)
    order = torch.argsort(stamps)
    stamps, chunks = stamps[order], chunks[order]
    raw_dir = date_dir / "stereo" / "centre"
    _list_raw(raw_dir, stamps, chunks, ts_file)
    kept, poses, excluded, dropped = _ground_truth(date_dir, stamps, max_gap_us)
    kept_stamps = stamps[kept].tolist()

    out_dir = prepared_dir(root, date) / f"centre_{size}"
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out_dir)  # of an interrupted run
    # The raw size is the same for every frame of a traverse; take it from the first.
    raw_wh = check_image(raw_dir / f"{kept_stamps[0]}.png")
    expected = short_side_size(raw_wh[0], raw_wh[1], size)

    def one(stamp: int) -> str:
        target = out_dir / f"{stamp}.png"
        state = _cached_ok(target, expected)
        if state:
            return "reused"
        raw = read_raw_image(raw_dir / f"{stamp}.png")
        if (raw.shape[1], raw.shape[0]) != raw_wh:
            raise DatasetError(
                raw_dir / f"{stamp}.png",
                f"raw image is {raw.shape[1]}x{raw.shape[0]}, the traverse's first is {raw_wh[0]}x{raw_wh[1]}",
            )
        rgb = cv2.resize(demosaic(raw, "gbrg"), expected, interpolation=cv2.INTER_AREA)
        _write_png_atomic(target, rgb)
        return "written" if state is None else "redone"

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        outcome = list(pool.map(one, kept_stamps))
    keep = set(kept_stamps)
    stale = sorted(
        p
        for p in out_dir.iterdir()
        if p.suffix == ".png" and p.stem.isdigit() and int(p.stem) not in keep
    )
    for p in stale:  # frames of an earlier run whose ground truth is now excluded
        p.unlink()

    cache = prepared_dir(root, date)
    write_tum(
        cache / "poses.txt",
        torch.tensor(kept_stamps),
        pp.SE3(poses),
        stamp_unit="us",
        header="timestamp(s) northing easting down qx qy qz qw  (INS interpolated, camera-to-world)",
    )
    summary = {
        "frames_listed": len(stamps),
        "frames_prepared": len(kept_stamps),
        "written": outcome.count("written"),
        "reused": outcome.count("reused"),
        "redone": outcome.count("redone"),
        "removed_stale": len(stale),
        "excluded": len(excluded),
        "ins_rows_not_good": dropped,
        "image_size": list(expected),
    }
    write_json(cache / "report.json", {**summary, "excluded_frames": excluded})
    summary["report"] = str(cache / "report.json")
    if excluded:
        summary["first_excluded"] = excluded[0]
    return summary


def prepare_robotcar(
    root: str | Path,
    dates: list[str] | None = None,
    *,
    size: int = 256,
    workers: int = 2,
    max_gap_us: int = DEFAULT_MAX_GAP_US,
) -> dict[str, Any]:
    """Prepare the traverses ``dates`` (default: every folder under ``root`` with a ``stereo.timestamps``).

    Returns ``{"root", "size", "dates": {date: summary}}``; each summary counts frames
    listed, prepared, written, reused, redone (corrupt cache) and excluded (no good INS).
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "dataset root folder does not exist")
    check_size(size)
    if dates is None or len(dates) == 0:
        dates = sorted(p.name for p in root.iterdir() if (p / "stereo.timestamps").is_file())
        if not dates:
            raise DatasetError(root, "no traverse folder with a stereo.timestamps file")
    return {
        "root": str(root),
        "size": size,
        "dates": {d: _prepare_date(root, d, size, workers, max_gap_us) for d in dates},
    }
