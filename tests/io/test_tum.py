"""TUM files: exact round trips, one rule set for stamps, comments and errors naming the line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pypose as pp
import pytest
import torch
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from geoloc.io import FormatError, format_stamp, parse_stamp, read_tum, write_tum
from geoloc.io.tum import NORM_TOLERANCE

STAMPS_US = torch.tensor([1403636579763555, 1403636579813555, 1403636580000000, -1])


def _poses(m: int, seed: int = 0) -> pp.LieTensor:
    g = torch.Generator().manual_seed(seed)
    t = torch.randn(m, 3, generator=g, dtype=torch.float64) * 100
    q = torch.randn(m, 4, generator=g, dtype=torch.float64)
    return pp.SE3(torch.cat([t, q / q.norm(dim=-1, keepdim=True)], dim=-1))  # half have w < 0


def _with_nan(poses: pp.LieTensor, i: int) -> pp.LieTensor:
    x = poses.tensor().clone()
    x[i, 0] = float("nan")
    return pp.SE3(x)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "poses.txt"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("unit", "stamps", "first"),
    [("frame", torch.arange(0, 60, 3), "0"), ("us", STAMPS_US, "1403636579.763555")],
)
def test_round_trip_is_bit_exact(tmp_path: Path, unit, stamps, first) -> None:
    poses = _poses(len(stamps))
    path = write_tum(tmp_path / "a.txt", stamps, poses, stamp_unit=unit)
    assert path.read_text().split()[0] == first
    back_stamps, back = read_tum(path, stamp_unit=unit)
    assert torch.equal(back_stamps, stamps)
    written = np.loadtxt(path)[:, 1:]
    # What was read is exactly what the file says, and the file says the poses to the bit.
    assert np.array_equal(back.tensor().numpy(), written)
    assert torch.equal(back.tensor()[:, :3], poses.tensor()[:, :3])
    q, q_back = poses.tensor()[:, 3:], back.tensor()[:, 3:]
    assert bool((q_back[:, 3] >= 0).all())
    torch.testing.assert_close(q_back, q * torch.sign(q[:, 3:]), rtol=0, atol=4e-16)
    again = write_tum(tmp_path / "b.txt", back_stamps, back, stamp_unit=unit)
    assert again.read_text() == path.read_text()


def test_us_stamps_are_written_as_exact_seconds(tmp_path: Path) -> None:
    path = write_tum(tmp_path / "t.txt", STAMPS_US, _poses(4), stamp_unit="us")
    assert [line.split()[0] for line in path.read_text().splitlines()] == [
        "1403636579.763555",
        "1403636579.813555",
        "1403636580.000000",
        "-0.000001",
    ]


def test_parse_and_format_stamp() -> None:
    assert parse_stamp("1305031102.175304", "us") == 1305031102175304
    assert parse_stamp("7", "us") == 7_000_000
    assert parse_stamp("1.3e3", "us") == 1_300_000_000
    # Below the microsecond: to the nearest one, half to even.
    assert parse_stamp("1.0000004", "us") == 1_000_000
    assert parse_stamp("1.0000005", "us") == 1_000_000
    assert parse_stamp("1.0000015", "us") == 1_000_002
    assert parse_stamp("1.305031102175303936e+09", "us") == 1305031102175304
    assert parse_stamp("12", "frame") == 12 and parse_stamp("12.000", "frame") == 12
    assert format_stamp(1305031102175304, "us") == "1305031102.175304"
    assert format_stamp(12, "frame") == "12"
    for text, unit, message in (
        ("abc", "us", "not a number"),
        ("nan", "us", "not finite"),
        ("-inf", "frame", "not finite"),
        ("12.5", "frame", "not a whole frame number"),
        ("1e20", "frame", "out of range"),
        ("1e13", "us", "out of range"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_stamp(text, unit)
    with pytest.raises(ValueError, match="stamp_unit"):
        parse_stamp("1", "ns")


def test_evo_files_read_as_the_microseconds_they_mean(tmp_path: Path) -> None:
    stamps_s = np.array([1305031102.175304, 1305031102.211214, 1305031102.243211])
    traj = PoseTrajectory3D(
        positions_xyz=np.arange(9.0).reshape(3, 3),
        orientations_quat_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)),
        timestamps=stamps_s,
    )
    path = tmp_path / "evo.txt"
    file_interface.write_tum_trajectory_file(str(path), traj)
    assert "e+09" in path.read_text()  # evo writes %.18e
    stamps, poses = read_tum(path, stamp_unit="us")
    assert stamps.tolist() == [1305031102175304, 1305031102211214, 1305031102243211]
    np.testing.assert_array_equal(poses.tensor()[:, :3].numpy(), traj.positions_xyz)


def test_comments_blank_lines_and_line_endings(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "# timestamp tx ty tz qx qy qz qw\r\n"
        "\r\n"
        "   # indented comment\n"
        "2 1 2 3 0 0 0 1  # inline comment\n"
        "\t\n"
        "1 4 5 6 0 0 0 1#no space\n",
    )
    stamps, poses = read_tum(path, stamp_unit="frame")
    assert stamps.tolist() == [2, 1]  # file order, not sorted
    assert poses.tensor()[:, :3].tolist() == [[1, 2, 3], [4, 5, 6]]


def test_nearly_unit_quaternions_are_normalized(tmp_path: Path) -> None:
    off = 0.5 * NORM_TOLERANCE  # as a file written with four decimals is off
    path = _write(tmp_path, f"0 0 0 0 0 0 0 {1 + off!r}\n1 0 0 0 0.6 0 0 {0.8 - off!r}\n")
    _, poses = read_tum(path, stamp_unit="frame")
    q = poses.tensor()[:, 3:]
    assert q[0].tolist() == [0, 0, 0, 1]
    torch.testing.assert_close(
        q.norm(dim=-1), torch.ones(2, dtype=torch.float64), rtol=0, atol=1e-15
    )


@pytest.mark.parametrize("w", ["2", "0.5", "1.01"])
def test_quaternions_off_unit_norm_are_refused(tmp_path: Path, w: str) -> None:
    path = _write(tmp_path, f"# header\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 {w}\n")
    with pytest.raises(
        FormatError,
        match=rf"^{path}: line 3: the quaternion's norm is {float(w):g}, not 1 "
        rf"\(tolerance {NORM_TOLERANCE:g}\)",
    ):
        read_tum(path, stamp_unit="frame")


@pytest.mark.parametrize(
    ("text", "unit", "line", "message"),
    [
        ("# header\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n", "frame", 3, "expected 8 fields"),
        ("0 0 0 0 0 0 0 1 9\n", "frame", 1, "expected 8 fields .*got 9"),
        ("x 0 0 0 0 0 0 1\n", "us", 1, "timestamp 'x' is not a number"),
        ("0.5 0 0 0 0 0 0 1\n", "frame", 1, "timestamp '0.5' is not a whole frame number"),
        ("0 0 nan 0 0 0 0 1\n", "frame", 1, "value 'nan' is not finite"),
        ("0 0 0 0 0 inf 0 1\n", "frame", 1, "value 'inf' is not finite"),
        ("0 0 0 0 0 0 0 one\n", "frame", 1, "value 'one' is not a number"),
        ("0 0 0 0 0 0 0 0\n", "frame", 1, r"the quaternion has \(near\) zero norm"),
        (
            "# a\n1.5 0 0 0 0 0 0 1\n\n1.50 0 0 0 0 0 0 1\n",
            "us",
            4,
            r"duplicate timestamp 1.50 \(the same as line 2\)",
        ),
        (
            "1.0000001 0 0 0 0 0 0 1\n1.0000004 0 0 0 0 0 0 1\n",
            "us",
            2,
            r"duplicate timestamp 1.0000004 \(the same as line 1\)",
        ),
        ("# only a comment\n\n", "us", None, "no poses$"),
    ],
)
def test_errors_name_the_file_and_line(tmp_path: Path, text, unit, line, message) -> None:
    path = _write(tmp_path, text)
    where = "" if line is None else f"line {line}: "
    with pytest.raises(FormatError, match=rf"^{path}: {where}{message}") as info:
        read_tum(path, stamp_unit=unit)
    assert info.value.path == path and info.value.line == line


def test_not_text_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "poses.txt"
    path.write_bytes(b"0 0 0 0 0 0 0 1\n\xff\xfe\n")
    with pytest.raises(
        FormatError, match=r"poses.txt: line 2: not UTF-8 text: byte 0xff at byte offset 16"
    ):
        read_tum(path, stamp_unit="frame")
    with pytest.raises(FileNotFoundError):
        read_tum(tmp_path / "missing.txt", stamp_unit="frame")


def test_header_is_written_as_comments(tmp_path: Path) -> None:
    path = write_tum(
        tmp_path / "t.txt", torch.arange(2), _poses(2), stamp_unit="frame", header="one\ntwo"
    )
    assert path.read_text().splitlines()[:2] == ["# one", "# two"]
    assert read_tum(path, stamp_unit="frame")[0].tolist() == [0, 1]


def test_write_refuses_what_it_could_not_read_back(tmp_path: Path) -> None:
    poses = _poses(5)
    cases = [
        ((torch.arange(4), poses), {}, "one stamp per pose"),
        ((torch.arange(5.0), poses), {}, "stamps must be integers"),
        ((torch.tensor([0, 1, 2, 1, 4]), poses), {}, "stamp 1 occurs more than once"),
        (
            (torch.arange(5), _with_nan(poses, 3)),
            {},
            r"1 pose\(s\) are not finite, the first at index 3",
        ),
        ((torch.arange(5), poses.tensor()), {}, "expected a pypose SE3 LieTensor"),
        ((torch.arange(5), poses), {"stamp_unit": "ns"}, "stamp_unit"),
    ]
    for args, options, message in cases:
        with pytest.raises(ValueError, match=message):
            write_tum(tmp_path / "x.txt", *args, **{"stamp_unit": "frame", **options})
    assert not list(tmp_path.iterdir())
