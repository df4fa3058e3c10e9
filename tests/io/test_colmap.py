"""COLMAP models, text and binary: the documented layouts read back, and every kind of bad file."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from geoloc.geometry import pose_to_matrix
from geoloc.io import FormatError, read_colmap_model
from geoloc.io.colmap import read_cameras, read_images, read_points3d
from tests.data.fixtures import trajectory
from tests.io.captures import (
    Camera,
    Image,
    cameras_bin,
    images_bin,
    images_from_poses,
    write_colmap_binary,
    write_colmap_text,
)

CAMERAS = [
    Camera(1, "OPENCV", 64, 48, [50.0, 51.0, 32.5, 24.5, 0.01, -0.002, 0.0, 0.0]),
    Camera(3, "SIMPLE_RADIAL", 64, 48, [49.0, 32.0, 24.0, 0.003]),
]
POSES = trajectory(5, seed=3)
NAMES = [f"seq1/{i:06d}.png" for i in range(5)]


def _images() -> list[Image]:
    images = images_from_poses(NAMES, POSES)
    images[2].camera_id = 3
    return images


@pytest.fixture(params=["text", "binary"])
def model(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    write = write_colmap_text if request.param == "text" else write_colmap_binary
    return write(tmp_path / "sparse", CAMERAS, _images())


def test_reads_cameras_images_points_and_poses(model: Path) -> None:
    m = read_colmap_model(model)
    assert m.format == ("text" if (model / "cameras.txt").exists() else "binary")
    assert sorted(m.cameras) == [1, 3]
    cam = m.cameras[1]
    assert (cam.model, cam.width, cam.height) == ("OPENCV", 64, 48)
    assert cam.named_params()["k2"] == -0.002
    assert cam.pinhole() == {"fx": 50.0, "fy": 51.0, "cx": 32.0, "cy": 24.0}
    assert m.cameras[3].pinhole() == {"fx": 49.0, "fy": 49.0, "cx": 31.5, "cy": 23.5}
    assert [im.name for im in m.images] == NAMES and [im.image_id for im in m.images] == [
        5,
        4,
        3,
        2,
        1,
    ]
    assert m.images[2].camera_id == 3 and all(im.points2d == 2 for im in m.images)
    assert m.points3d is not None
    np.testing.assert_array_equal(m.points3d, [[0.5, -1.25, 3.0], [1.0, 2.0, 3.0]])
    # Camera-to-world poses equal the trajectory the world-to-camera numbers were made from.
    T = pose_to_matrix(m.poses()).numpy()
    np.testing.assert_allclose(T[:, :3, 3], POSES[:, :3], atol=1e-12)
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(
        T[:, :3, :3], Rotation.from_quat(POSES[:, 3:]).as_matrix(), atol=1e-12
    )


def test_points3d_may_be_absent_and_binary_is_preferred(tmp_path: Path) -> None:
    write_colmap_text(tmp_path, CAMERAS, _images(), points=False)
    assert read_colmap_model(tmp_path).points3d is None
    write_colmap_binary(tmp_path, CAMERAS, _images()[:2], points=False)
    assert read_colmap_model(tmp_path).format == "binary"
    assert len(read_colmap_model(tmp_path, format="text").images) == 5


def test_missing_model_files(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="does not exist"):
        read_colmap_model(tmp_path / "nope")
    (tmp_path / "cameras.txt").write_text("")
    with pytest.raises(FormatError, match=r"not a COLMAP text model: no images\.txt"):
        read_colmap_model(tmp_path)


def _text_error(tmp_path: Path, cameras: str, images: str) -> str:
    (tmp_path / "cameras.txt").write_text(cameras)
    (tmp_path / "images.txt").write_text(images)
    with pytest.raises(FormatError) as info:
        read_colmap_model(tmp_path)
    return str(info.value)


GOOD_CAMERA = "# comment\n1 PINHOLE 64 48 50 50 32 24\n"
GOOD_IMAGE = "1 1 0 0 0 0 0 0 1 a.png\n\n"


@pytest.mark.parametrize(
    ("cameras", "images", "where", "message"),
    [
        (
            "1 FISHEYE_X 64 48 50 32 24\n",
            GOOD_IMAGE,
            "cameras.txt: line 1",
            "unsupported camera model 'FISHEYE_X'",
        ),
        (
            "1 EQUIRECTANGULAR 64 48 64 48\n",
            GOOD_IMAGE,
            "cameras.txt: line 1",
            "unsupported camera model EQUIRECTANGULAR",
        ),
        (
            "\n1 PINHOLE 64 48 50 50 32\n",
            GOOD_IMAGE,
            "cameras.txt: line 2",
            "PINHOLE has 4 parameters",
        ),
        (
            "1 PINHOLE 64 x 50 50 32 24\n",
            GOOD_IMAGE,
            "cameras.txt: line 1",
            "HEIGHT 'x' is not an integer",
        ),
        (
            GOOD_CAMERA + "1 PINHOLE 64 48 50 50 32 24\n",
            GOOD_IMAGE,
            "cameras.txt: line 3",
            "duplicate camera id 1 (also at line 2)",
        ),
        (GOOD_CAMERA, "1 1 0 0 0 0 0 0 1\n\n", "images.txt: line 1", "got 9 fields"),
        (GOOD_CAMERA, "1 1 0 0 0 0 0 nan 1 a.png\n\n", "images.txt: line 1", "'nan' is not finite"),
        (
            GOOD_CAMERA,
            "1 0.9 0 0 0 0 0 0 1 a.png\n\n",
            "images.txt: line 1",
            "not a unit quaternion (norm 0.9",
        ),
        (
            GOOD_CAMERA,
            GOOD_IMAGE + "# c\n2 1 0 0 0 0 0 0 1 a.png\n1 2 3\n",
            "images.txt: line 4",
            "duplicate image name 'a.png' (also at line 1)",
        ),
        (
            GOOD_CAMERA,
            GOOD_IMAGE + "1 1 0 0 0 0 0 0 1 b.png\n\n",
            "images.txt: line 3",
            "duplicate image id 1",
        ),
        (
            GOOD_CAMERA,
            "1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0\n",
            "images.txt: line 2",
            "expected triples",
        ),
        (GOOD_CAMERA, "1 1 0 0 0 0 0 0 1 a.png", "images.txt: line 1", "no POINTS2D line"),
        (
            GOOD_CAMERA,
            "1 1 0 0 0 0 0 0 2 a.png\n\n",
            "images.txt: line 1",
            "uses camera 2, which is not in cameras.txt",
        ),
    ],
)
def test_text_errors_name_file_and_line(
    tmp_path: Path, cameras: str, images: str, where: str, message: str
) -> None:
    text = _text_error(tmp_path, cameras, images)
    assert f"{where}: " in text and message in text, text


def test_text_points3d_errors(tmp_path: Path) -> None:
    path = tmp_path / "points3D.txt"
    path.write_text("1 0 0 0 1 2 3 0.5 1\n")
    with pytest.raises(FormatError, match=r"points3D\.txt: line 1: expected .* got 9 fields"):
        read_points3d(path)
    path.write_text("# x\n1 0 0 0 1 2 300 0.5\n")
    with pytest.raises(FormatError, match=r"line 2: colour 300 is not in 0-255"):
        read_points3d(path)


def test_image_names_may_hold_spaces_in_text(tmp_path: Path) -> None:
    (tmp_path / "cameras.txt").write_text(GOOD_CAMERA)
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 1 my shot 01.png\n\n")
    assert read_colmap_model(tmp_path).images[0].name == "my shot 01.png"


def test_six_digit_quaternions_are_accepted(tmp_path: Path) -> None:
    (tmp_path / "cameras.txt").write_text(GOOD_CAMERA)
    (tmp_path / "images.txt").write_text(
        "1 0.851773 0.0165051 0.503764 -0.142941 0 0 0 1 a.png\n\n"
    )
    assert read_colmap_model(tmp_path).poses().shape == (1, 7)


def test_binary_errors_name_record_and_byte(tmp_path: Path) -> None:
    path = tmp_path / "cameras.bin"
    good = cameras_bin(CAMERAS)
    path.write_bytes(good[:-4])
    with pytest.raises(
        FormatError, match=r"cameras\.bin: record 1 \(byte 96\): truncated at byte 120"
    ):
        read_cameras(path)
    path.write_bytes(good + b"\0\0")
    with pytest.raises(FormatError, match=r"byte 152: 2 bytes after the last of the 2 records"):
        read_cameras(path)
    bad = bytearray(good)
    struct.pack_into("<i", bad, 8 + 4, 42)  # model id of record 0
    path.write_bytes(bytes(bad))
    with pytest.raises(
        FormatError, match=r"record 0 \(byte 8\): camera 1: unsupported camera model with id 42"
    ):
        read_cameras(path)
    path.write_bytes(b"\1\0")
    with pytest.raises(FormatError, match="header: truncated"):
        read_cameras(path)

    path = tmp_path / "images.bin"
    images = _images()
    good = images_bin(images)
    record1 = 8 + 64 + len(NAMES[0]) + 1 + 8 + 2 * 24
    path.write_bytes(good[: record1 + 70])
    with pytest.raises(
        FormatError,
        match=rf"images\.bin: record 1 \(byte {record1}\): the image name .* has no final",
    ):
        read_images(path)
    images[1].qvec = [0.5, 0.0, 0.0, 0.0]
    path.write_bytes(images_bin(images))
    with pytest.raises(
        FormatError, match=rf"record 1 \(byte {record1}\): image 4: qvec .* not a unit quaternion"
    ):
        read_images(path)
    images = _images()
    images[3].name = NAMES[0]
    path.write_bytes(images_bin(images))
    with pytest.raises(
        FormatError,
        match=r"record 3 \(byte \d+\): duplicate image name 'seq1/000000.png' \(also at record 0 \(byte 8\)\)",
    ):
        read_images(path)
    path.write_bytes(good[:-10])
    with pytest.raises(FormatError, match=r"record 4 \(byte \d+\): truncated"):
        read_images(path)


def test_binary_points3d_truncated(tmp_path: Path) -> None:
    from tests.io.captures import points_bin

    path = tmp_path / "points3D.bin"
    path.write_bytes(points_bin()[:-5])
    with pytest.raises(FormatError, match=r"points3D\.bin: record 1 \(byte 75\): truncated"):
        read_points3d(path)
