"""hloc-style pose lists and transforms.json: conventions read back, bad files named by line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geoloc.geometry import pose_to_matrix
from geoloc.io import FormatError, looks_like_pose_list, read_pose_list, read_transforms
from tests.data.fixtures import trajectory
from tests.io.captures import world_to_camera, write_transforms


def test_pose_list_is_world_to_camera_and_ignores_extra_columns(tmp_path: Path) -> None:
    poses = trajectory(4, seed=1)
    lines = ["# name qw qx qy qz tx ty tz"]
    for i, row in enumerate(poses):
        q, t = world_to_camera(row)
        lines.append(
            f"seq-01/frame-{i:06d}.color.png "
            + " ".join(repr(float(v)) for v in [*q, *t])
            + " 585.0 17"
        )
    path = tmp_path / "poses.txt"
    path.write_text("\n".join(lines) + "\n\n")
    names, P = read_pose_list(path)
    assert names == [f"seq-01/frame-{i:06d}.color.png" for i in range(4)]
    T = pose_to_matrix(P).numpy()
    np.testing.assert_allclose(T[:, :3, 3], poses[:, :3], atol=1e-12)
    np.testing.assert_allclose(
        T[:, :3, :3], Rotation.from_quat(poses[:, 3:]).as_matrix(), atol=1e-12
    )
    assert looks_like_pose_list(path)
    (tmp_path / "tum.txt").write_text("# stamp\n0 0 0 0 0 0 0 1\n")
    assert not looks_like_pose_list(tmp_path / "tum.txt")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "a.png 1 0 0 0 0 0\n",
            "line 1: expected 'name qw qx qy qz tx ty tz [extra columns]', got 7 fields",
        ),
        ("# c\na.png 1 0 0 0 0 0 x\n", "line 2: image a.png: value 'x' is not a number"),
        ("a.png 1 0 0 0 0 0 inf\n", "line 1: image a.png: value 'inf' is not finite"),
        (
            "a.png 2 0 0 0 0 0 0\n",
            "line 1: image a.png: qw qx qy qz ['2', '0', '0', '0'] is not a unit quaternion",
        ),
        (
            "a.png 1 0 0 0 0 0 0\nb.png 1 0 0 0 0 0 0\na.png 1 0 0 0 1 1 1\n",
            "line 3: duplicate image name a.png (the same as line 1)",
        ),
        ("# only comments\n", "no poses"),
    ],
)
def test_pose_list_errors(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "list.txt"
    path.write_text(text)
    with pytest.raises(FormatError) as info:
        read_pose_list(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)


def test_transforms_opengl_camera_becomes_opencv(tmp_path: Path) -> None:
    poses = trajectory(3, seed=2)
    path = write_transforms(
        tmp_path / "capture" / "transforms.json",
        ["images/frame_00001.png", "images/frame_00002.png", "images/frame_00003"],
        poses,
        (64, 48),
        applied_scale=1.0,
    )
    (tmp_path / "capture" / "images").mkdir()
    (tmp_path / "capture" / "images" / "frame_00003.png").write_bytes(b"")
    capture = read_transforms(path)
    assert capture.camera["camera_model"] == "OPENCV" and capture.camera["w"] == 64
    assert capture.extra == {"applied_scale": 1.0} and not capture.per_frame_intrinsics
    assert capture.frames[0].image == tmp_path / "capture" / "images" / "frame_00001.png"
    assert capture.frames[2].image.name == "frame_00003.png"  # no extension: .png, as instant-ngp
    line = next(n for n, t in enumerate(path.read_text().splitlines(), 1) if "frame_00002" in t)
    assert capture.frames[1].where == f"frames[1] (line {line})"
    T = pose_to_matrix(capture.poses()).numpy()
    np.testing.assert_allclose(T[:, :3, 3], poses[:, :3], atol=1e-12)
    np.testing.assert_allclose(
        T[:, :3, :3], Rotation.from_quat(poses[:, 3:]).as_matrix(), atol=1e-12
    )
    # The stored matrix is the OpenGL one: its z column points backwards (-forward).
    stored = capture.frames[0].matrix.numpy()
    np.testing.assert_allclose(stored[:3, 2], -T[0, :3, 2], atol=1e-12)
    np.testing.assert_allclose(stored[:3, 1], -T[0, :3, 1], atol=1e-12)


def test_transforms_per_frame_intrinsics(tmp_path: Path) -> None:
    data = {
        "camera_angle_x": 0.8,
        "frames": [
            {
                "file_path": "a.png",
                "transform_matrix": np.eye(4).tolist(),
                "fl_x": 40.0,
                "w": 64,
                "h": 48,
            },
            {"file_path": "b.png", "transform_matrix": np.eye(4)[:3].tolist()},
        ],
    }
    (tmp_path / "t.json").write_text(json.dumps(data))
    capture = read_transforms(tmp_path / "t.json")
    assert capture.per_frame_intrinsics
    assert capture.frames[0].intrinsics == {"camera_angle_x": 0.8, "fl_x": 40.0, "w": 64, "h": 48}
    assert capture.frames[1].intrinsics == {"camera_angle_x": 0.8}
    assert capture.poses().shape == (2, 7)


def _frames(*frames: object, **top: object) -> str:
    return json.dumps({**top, "frames": list(frames)}, indent=1)


EYE = np.eye(4).tolist()
SCALED = (np.diag([1.1, 1.0, 1.0, 1.0])).tolist()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{\n  "frames": [\n', "line 3: invalid JSON"),
        ("[]", "expected a JSON object"),
        (json.dumps({"camera_model": "OPENCV"}), "no 'frames' list"),
        (_frames(), "'frames' is empty"),
        (_frames({"transform_matrix": EYE}), "frames[0]: no file_path"),
        (_frames({"file_path": "a.png"}), "frames[0] (line 4): a.png: no transform_matrix"),
        (
            _frames({"file_path": "a.png", "transform_matrix": [[1, 0, 0]]}),
            "frames[0] (line 4): a.png: transform_matrix must be 4 rows",
        ),
        (_frames({"file_path": "a.png", "transform_matrix": [[1, 0, 0, "x"]] * 4}), "not a number"),
        (
            _frames({"file_path": "a.png", "transform_matrix": [[math.nan] * 4] * 4}).replace(
                "NaN", "NaN"
            ),
            "not finite",
        ),
        (
            _frames(
                {"file_path": "a.png", "transform_matrix": EYE}, camera_model="EQUIRECTANGULAR"
            ),
            "unsupported camera_model 'EQUIRECTANGULAR'",
        ),
        (
            _frames({"file_path": "a.png", "transform_matrix": EYE, "camera_model": "ODD"}),
            "frames[0] (line 4): unsupported camera_model 'ODD'",
        ),
    ],
)
def test_transforms_errors(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "transforms.json"
    path.write_text(text)
    with pytest.raises(FormatError) as info:
        read_transforms(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value), str(info.value)


def test_transforms_non_rigid_matrix(tmp_path: Path) -> None:
    path = tmp_path / "transforms.json"
    path.write_text(
        _frames(
            {"file_path": "a.png", "transform_matrix": EYE},
            {"file_path": "b.png", "transform_matrix": SCALED},
        )
    )
    capture = read_transforms(path)
    with pytest.raises(
        FormatError,
        match=r"frames\[1\] \(line \d+\): not a rigid transform: transform_matrix: rotation block is not orthonormal",
    ):
        capture.poses()
    off = np.eye(4)
    off[0, 0] = 1.001
    path.write_text(_frames({"file_path": "a.png", "transform_matrix": off.tolist()}))
    with pytest.raises(FormatError, match="not orthonormal"):
        read_transforms(path).poses()
    assert read_transforms(path).poses(orthonormalize=True).shape == (1, 7)
    bottom = np.eye(4)
    bottom[3, 0] = 0.5
    path.write_text(_frames({"file_path": "a.png", "transform_matrix": bottom.tolist()}))
    with pytest.raises(FormatError, match="bottom row must be"):
        read_transforms(path).poses()
