"""Build a scene's map from its training frames: features, and their 3D points from depth or SfM.

Every ``every``-th frame of each sequence of ``split`` is a map frame. Its image is brought to
the working size (:mod:`~geoloc.mapping.features`), its keypoints detected, and each keypoint
gets a 3D point in the scene's world:

- from **depth** (7-Scenes-format scenes: 7-Scenes, ``geoloc synth``'s, imported scenes given
  depth maps): the z-depth at the keypoint (nearest depth pixel) lifted with the scene's
  intrinsics and moved by the frame's pose. A keypoint without valid depth is dropped, and so
  is one on a depth edge: where the depths around it (a window of about one working-size
  pixel) spread by more than ``edge_tolerance`` of its depth, its point could fall between
  the foreground and the background. ``depth_dir`` reads the depth maps from another folder
  with the scene's layout (``DIR/seq-XX/frame-XXXXXX.depth.png``): 7-Scenes' own depth is not
  registered to its colour images (docs/datasets.md), rendered depth is.
- from **SfM** (a scene ``geoloc import colmap`` wrote from a model with ``points3D``; its
  ``sfm/`` folder): a keypoint within ``sfm_radius_px`` (working-size pixels) of one of the
  frame's triangulated COLMAP observations takes that observation's 3D point; the others are
  dropped.

``source="auto"`` takes SfM points when the scene has them, else depth; a scene with neither is
refused with an error naming the dataset and what is missing. Map frames left without any
point are not kept (counted in the map's ``build`` record).

Which function to use: :meth:`geoloc.mapping.SceneMap.build` (``geoloc map build``), which
calls :func:`build_fields` and keeps its result.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from geoloc.data import open_scene
from geoloc.data.depth import depth_path, scene_intrinsics
from geoloc.data.errors import DatasetError
from geoloc.data.images import read_depth16, read_image
from geoloc.data.importing.record import read_import_record
from geoloc.data.importing.sfm import read_scene_sfm
from geoloc.geometry import backproject_pixels, transform_points
from geoloc.mapping.features import FeatureOptions, extract, resize_to_working

__all__ = ["MapSource", "build_fields", "scaled_intrinsics", "scaled_xy"]

MapSource = Literal["auto", "depth", "sfm"]
_INVALID_MM = (0, 65535)


def scaled_intrinsics(K: np.ndarray, size: tuple[int, int], to: tuple[int, int]) -> np.ndarray:
    """``K`` stated at ``size`` ``(width, height)`` for the image resized to ``to`` (pixel centres kept)."""
    sx, sy = to[0] / size[0], to[1] / size[1]
    out = np.array(K, dtype=np.float64, copy=True)
    out[0, 0], out[1, 1] = K[0, 0] * sx, K[1, 1] * sy
    out[0, 2], out[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    return out


def _camera(scene_dir: Path) -> tuple[np.ndarray, tuple[int, int], str]:
    """``K`` at the size it is stated for, that size, and where it comes from."""
    record = read_import_record(scene_dir)
    if record is not None:
        cams = record.get("cameras", {})
        pins = [c.get("pinhole") for c in cams.values()]
        if len(pins) != 1 or pins[0] is None:
            raise DatasetError(
                scene_dir / "scene.json",
                f"a map needs one pinhole camera for the scene, the import recorded {len(pins)} "
                "(or none with intrinsics)",
            )
        p, size = pins[0], record["image_size"]
        K = np.array([[p["fx"], 0, p["cx"]], [0, p["fy"], p["cy"]], [0, 0, 1]], dtype=np.float64)
        return K, (int(size["width"]), int(size["height"])), str(scene_dir / "scene.json")
    d = scene_intrinsics(scene_dir)
    K = np.array([[d.fx, 0, d.cx], [0, d.fy, d.cy], [0, 0, 1]], dtype=np.float64)
    return K, d.size, d.source


def _read_depth(path: Path) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(path, "no depth map for this map frame")
    mm = read_depth16(path)
    depth = mm.astype(np.float32) / 1000.0
    depth[np.isin(mm, _INVALID_MM)] = 0.0
    return depth


def _depth_points(
    xy: np.ndarray,
    depth: np.ndarray,
    work: tuple[int, int],
    edge_tolerance: float,
    path: Path,
) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """z-depths of keypoints (working-size pixels), the mask of those kept, and drop counts."""
    h, w = depth.shape
    sx, sy = w / work[0], h / work[1]
    if abs(sx - sy) > 0.02 * max(sx, sy):
        raise DatasetError(path, f"depth map is {w}x{h}, not of the colour image's aspect")
    u = np.clip(np.rint((xy[:, 0] + 0.5) * sx - 0.5).astype(int), 0, w - 1)
    v = np.clip(np.rint((xy[:, 1] + 0.5) * sy - 0.5).astype(int), 0, h - 1)
    r = max(1, round(sx))
    z = depth[v, u]
    lo = np.full(len(xy), np.inf, np.float32)
    hi = np.zeros(len(xy), np.float32)
    for dv in range(-r, r + 1):
        for du in range(-r, r + 1):
            n = depth[np.clip(v + dv, 0, h - 1), np.clip(u + du, 0, w - 1)]
            lo = np.minimum(lo, np.where(n > 0, n, 0.0))
            hi = np.maximum(hi, n)
    valid = z > 0
    edge = valid & ((lo <= 0) | (hi - lo > edge_tolerance * z))
    keep = valid & ~edge
    return z, keep, {"no_depth": int((~valid).sum()), "depth_edge": int(edge.sum())}


def _sfm_rows(
    xy: np.ndarray, obs_xy: np.ndarray, obs_row: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """For each keypoint the row of the nearest observation within ``radius``, and the mask."""
    if not len(obs_xy) or not len(xy):
        return np.zeros(len(xy), np.int64), np.zeros(len(xy), bool)
    d2 = ((xy[:, None, :].astype(np.float64) - obs_xy[None]) ** 2).sum(-1)
    nearest = d2.argmin(1)
    keep = d2[np.arange(len(xy)), nearest] <= radius * radius
    return obs_row[nearest], keep


def _no_points_error(dataset: str, scene_dir: Path | None, why: str) -> ValueError:
    return ValueError(
        f"{dataset} scene {scene_dir}: cannot build a map: {why}. A map needs depth maps "
        "(frame-XXXXXX.depth.png beside each colour image, or --depth-dir DIR with the same "
        "layout) or SfM points (a scene imported with geoloc import colmap from a model with "
        "points3D)"
    )


def build_fields(
    dataset: str,
    root: str | os.PathLike,
    scene: str,
    *,
    split: str = "train",
    every: int = 16,
    features: FeatureOptions | str = "sift",
    source: MapSource = "auto",
    depth_dir: str | os.PathLike | None = None,
    edge_tolerance: float = 0.05,
    sfm_radius_px: float = 1.5,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The fields of :class:`~geoloc.mapping.SceneMap` for ``scene``'s map from every
    ``every``-th frame of ``split`` (module doc)."""
    if every < 1:
        raise ValueError(f"every: expected a positive integer, got {every}")
    if source not in ("auto", "depth", "sfm"):
        raise ValueError(f"source: expected auto, depth or sfm, got {source!r}")
    options = FeatureOptions(kind=features) if isinstance(features, str) else features  # type: ignore[arg-type]
    s = open_scene(dataset, Path(root), scene)
    scene_dir = getattr(s, "scene_dir", None)
    if dataset != "7scenes" or not isinstance(scene_dir, Path):
        raise _no_points_error(
            dataset,
            Path(root) / scene,
            f"the {dataset} dataset has neither depth maps nor SfM points in geoloc",
        )
    sequences = s.raw_sequences(split)  # type: ignore[arg-type]
    sfm = read_scene_sfm(scene_dir) if source in ("auto", "sfm") and depth_dir is None else None
    if source == "sfm" and sfm is None:
        raise _no_points_error(dataset, scene_dir, "it has no sfm/ folder (no SfM points)")
    kind = "sfm" if sfm is not None else "depth"
    depth_root = Path(depth_dir) if depth_dir is not None else None
    if depth_root is not None and not depth_root.is_dir():
        raise ValueError(f"--depth-dir {depth_root}: no such folder")
    if kind == "depth":
        first = sequences[0].image_paths[0]
        probe = (
            depth_root / first.relative_to(scene_dir).parent / depth_path(first).name
            if depth_root is not None
            else depth_path(first)
        )
        if not probe.is_file():
            raise _no_points_error(dataset, scene_dir, f"no depth map {probe} and no sfm/ folder")
    K_src, src_size, k_source = _camera(scene_dir)

    poses, names, kp, desc, pts, counts = [], [], [], [], [], []
    dropped = {"no_depth": 0, "depth_edge": 0, "no_sfm_point": 0, "frames_without_points": 0}
    work: tuple[int, int] | None = None
    K = np.eye(3)
    t0 = time.perf_counter()
    for seq in sequences:
        P = seq.poses.double()
        for i in range(0, len(seq), every):
            image_path = seq.image_paths[i]
            rgb = read_image(image_path)
            if abs(rgb.shape[1] / rgb.shape[0] - src_size[0] / src_size[1]) > 0.01:
                raise DatasetError(
                    image_path,
                    f"image is {rgb.shape[1]}x{rgb.shape[0]}, not of the aspect of the intrinsics "
                    f"({k_source}: {src_size[0]}x{src_size[1]})",
                )
            grey = resize_to_working(rgb, options.shorter_side)
            size = (grey.shape[1], grey.shape[0])
            if work is None:
                work, K = size, scaled_intrinsics(K_src, src_size, size)
            elif size != work:
                raise DatasetError(
                    image_path, f"image size differs from the scene's first ({work})"
                )
            f = extract(grey, options)
            name = image_path.relative_to(scene_dir).as_posix()
            if kind == "depth":
                dpath = (
                    depth_root
                    / image_path.relative_to(scene_dir).parent
                    / depth_path(image_path).name
                    if depth_root is not None
                    else depth_path(image_path)
                )
                z, keep, why = _depth_points(
                    f.keypoints, _read_depth(dpath), size, edge_tolerance, dpath
                )
                for key, n in why.items():
                    dropped[key] += n
                cam = backproject_pixels(
                    torch.from_numpy(K),
                    torch.from_numpy(f.keypoints[keep]).double(),
                    torch.from_numpy(z[keep]).double(),
                )
                world = transform_points(P[i], cam).numpy()
            else:
                assert sfm is not None
                if name not in sfm.observations:
                    raise DatasetError(sfm.folder / "index.json", f"frame {name} is not listed")
                obs_xy, obs_row = sfm.observations[name]
                rows, keep = _sfm_rows(
                    f.keypoints, scaled_xy(obs_xy, src_size, size), obs_row, sfm_radius_px
                )
                dropped["no_sfm_point"] += int((~keep).sum())
                world = sfm.points[rows[keep]]
            if not keep.any():
                dropped["frames_without_points"] += 1
                continue
            poses.append(P[i].tensor().numpy())
            names.append(name)
            kp.append(f.keypoints[keep])
            desc.append(f.descriptors[keep])
            pts.append(world.astype(np.float32))
            counts.append(int(keep.sum()))
    if not names:
        raise _no_points_error(dataset, scene_dir, "no map frame kept a single 3D point")
    assert work is not None
    if log:
        log(
            f"[map] {len(names)} map frames, {sum(counts)} points in {time.perf_counter() - t0:.1f} s"
        )
    return dict(
        scene={"dataset": dataset, "scene": scene},
        source={
            "kind": kind,
            "depth_dir": None if depth_root is None else str(depth_root.resolve()),
            "intrinsics_from": k_source,
            "edge_tolerance": edge_tolerance,
            "sfm_radius_px": sfm_radius_px,
        },
        features=options,
        image_size=work,
        intrinsics=K,
        frames=names,
        poses=np.stack(poses).astype(np.float64),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        keypoints=np.concatenate(kp).astype(np.float32),
        descriptors=np.concatenate(desc).astype(np.uint8),
        points=np.concatenate(pts).astype(np.float32),
        build_info={
            "split": split,
            "every": every,
            "dropped_keypoints": dropped,
            "points_per_frame": float(np.mean(counts)),
        },
    )


def scaled_xy(xy: np.ndarray, size: tuple[int, int], to: tuple[int, int]) -> np.ndarray:
    """Pixel coordinates at ``size`` for the image resized to ``to`` (OpenCV pixel centres)."""
    sx, sy = to[0] / size[0], to[1] / size[1]
    return np.stack([(xy[:, 0] + 0.5) * sx - 0.5, (xy[:, 1] + 0.5) * sy - 0.5], 1)
