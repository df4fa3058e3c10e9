"""Hand-written COLMAP models (text and binary) and transforms.json files, for tests.

Written from COLMAP's and nerfstudio's documented layouts with numpy, scipy and ``struct``,
independently of geoloc's readers and of its geometry layer, so a test that reads them back
checks geoloc against the formats rather than against itself.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "OPENCV": 4}


@dataclass
class Camera:
    camera_id: int
    model: str
    width: int
    height: int
    params: list[float]


@dataclass
class Image:
    image_id: int
    qvec: list[float]  # w x y z, world-to-camera
    tvec: list[float]
    camera_id: int
    name: str
    points2d: list[tuple[float, float, int]] = field(default_factory=list)


def world_to_camera(c2w: np.ndarray) -> tuple[list[float], list[float]]:
    """COLMAP's ``(qvec w x y z, tvec)`` of a camera-to-world ``[t, qx qy qz qw]`` row."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(c2w[3:]).as_matrix()
    T[:3, 3] = c2w[:3]
    W = np.linalg.inv(T)
    x, y, z, w = Rotation.from_matrix(W[:3, :3]).as_quat()
    return [float(w), float(x), float(y), float(z)], [float(v) for v in W[:3, 3]]


def images_from_poses(names: list[str], poses: np.ndarray, camera_id: int = 1) -> list[Image]:
    """One registered image per name, ids from 1 (in reverse order, as COLMAP does not sort)."""
    out = []
    for k, (name, row) in enumerate(zip(names, poses, strict=True)):
        q, t = world_to_camera(row)
        out.append(Image(len(names) - k, q, t, camera_id, name, [(1.5, 2.5, -1), (3.0, 4.0, 7)]))
    return out


def write_colmap_text(
    folder: Path, cameras: list[Camera], images: list[Image], points: bool = True
) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
    ]
    lines += [
        f"{c.camera_id} {c.model} {c.width} {c.height} " + " ".join(repr(v) for v in c.params)
        for c in cameras
    ]
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
    ]
    for im in images:
        values = " ".join(repr(float(v)) for v in [*im.qvec, *im.tvec])
        lines.append(f"{im.image_id} {values} {im.camera_id} {im.name}")
        lines.append(" ".join(f"{x!r} {y!r} {p}" for x, y, p in im.points2d))
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    if points:
        (folder / "points3D.txt").write_text(
            "# 3D point list\n1 0.5 -1.25 3.0 10 20 30 0.7 1 0 2 1\n7 1.0 2.0 3.0 0 0 255 0.1\n"
        )
    return folder


def cameras_bin(cameras: list[Camera]) -> bytes:
    data = struct.pack("<Q", len(cameras))
    for c in cameras:
        data += struct.pack("<iiQQ", c.camera_id, MODEL_IDS[c.model], c.width, c.height)
        data += struct.pack(f"<{len(c.params)}d", *c.params)
    return data


def images_bin(images: list[Image]) -> bytes:
    data = struct.pack("<Q", len(images))
    for im in images:
        data += struct.pack("<i7di", im.image_id, *im.qvec, *im.tvec, im.camera_id)
        data += im.name.encode() + b"\0"
        data += struct.pack("<Q", len(im.points2d))
        for x, y, p in im.points2d:
            data += struct.pack("<ddq", x, y, p)
    return data


def points_bin() -> bytes:
    data = struct.pack("<Q", 2)
    data += struct.pack("<Q3d3BdQ", 1, 0.5, -1.25, 3.0, 10, 20, 30, 0.7, 2) + struct.pack(
        "<4i", 1, 0, 2, 1
    )
    data += struct.pack("<Q3d3BdQ", 7, 1.0, 2.0, 3.0, 0, 0, 255, 0.1, 0)
    return data


def write_colmap_binary(
    folder: Path, cameras: list[Camera], images: list[Image], points: bool = True
) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.bin").write_bytes(cameras_bin(cameras))
    (folder / "images.bin").write_bytes(images_bin(images))
    if points:
        (folder / "points3D.bin").write_bytes(points_bin())
    return folder


def opengl_matrix(c2w: np.ndarray) -> list[list[float]]:
    """The ``transform_matrix`` of a camera-to-world OpenCV pose row: columns y and z negated."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(c2w[3:]).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = c2w[:3]
    return T.tolist()


def write_transforms(
    path: Path, file_paths: list[str], poses: np.ndarray, size: tuple[int, int], **top: object
) -> Path:
    """A nerfstudio-style transforms.json with shared OPENCV intrinsics (plus ``top`` keys)."""
    w, h = size
    data = {
        "camera_model": "OPENCV",
        "fl_x": 0.9 * w,
        "fl_y": 0.9 * w,
        "cx": w / 2,
        "cy": h / 2,
        "w": w,
        "h": h,
        "k1": 0.0,
        "k2": 0.0,
        "p1": 0.0,
        "p2": 0.0,
        **top,
        "frames": [
            {"file_path": fp, "transform_matrix": opengl_matrix(row)}
            for fp, row in zip(file_paths, poses, strict=True)
        ],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))
    return path


@dataclass
class Export:
    """A synthetic scene's frames as a capture: ``images/seqK/IIIIII.png`` plus the truth."""

    images: Path
    names: list[str]  # source names, "seq1/000000.png", in sequence order
    poses: np.ndarray  # (M, 7) camera-to-world [t, qx qy qz qw] float64, as the names
    size: tuple[int, int]


def export_synth(scene_root: Path, scene: str, out: Path, suffix: str = ".png") -> Export:
    """Copy a synthetic 7-Scenes-format scene's frames to ``out/images/seqK/IIIIII<suffix>``
    (re-encoded when ``suffix`` is ``.jpg``) and return the names and float64 poses."""
    import cv2

    from geoloc.data import open_scene

    s = open_scene("7scenes", scene_root, scene)
    names, rows = [], []
    size = (0, 0)
    for split in ("train", "test"):
        for seq in s.sequences(split):
            k = int(seq.name.split("-")[1])
            for i, (path, row) in enumerate(
                zip(seq.image_paths, seq.poses.tensor().numpy(), strict=True)
            ):
                name = f"seq{k}/{i:06d}{suffix}"
                dst = out / "images" / name
                dst.parent.mkdir(parents=True, exist_ok=True)
                image = cv2.imread(str(path))
                size = (image.shape[1], image.shape[0])
                assert cv2.imwrite(str(dst), image)
                names.append(name)
                rows.append(row)
    return Export(out / "images", names, np.array(rows, dtype=np.float64), size)
