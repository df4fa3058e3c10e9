"""Image folders in natural order, stamps from names or a stamps file, videos through OpenCV."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from geoloc.data.errors import DatasetError
from geoloc.io import FormatError
from geoloc.localize.frames import (
    frame_number,
    list_images,
    natural_key,
    open_source,
    read_stamps_file,
    stamps_from_names,
    video_frames,
)


def _touch(folder: Path, *names: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"x")


def test_natural_order_and_frame_numbers() -> None:
    names = ["img10.png", "img9.png", "img100.png", "a.png"]
    assert sorted(names, key=natural_key) == ["a.png", "img9.png", "img10.png", "img100.png"]
    assert frame_number("frame-000012.color.png") == 12
    assert frame_number("seq2_frame10.jpg") == 10 and frame_number("left.png") is None


def test_a_seven_scenes_folder_gives_its_colour_frames(tmp_path: Path) -> None:
    names = [
        f"frame-{i:06d}.{kind}"
        for i in (0, 1, 10, 2)
        for kind in ("color.png", "depth.png", "pose.txt")
    ]
    _touch(tmp_path / "seq", *names, ".hidden.png")
    (tmp_path / "seq" / "sub").mkdir()
    got = [p.name for p in list_images(tmp_path / "seq")]
    assert got == [f"frame-{i:06d}.color.png" for i in (0, 1, 2, 10)]
    _touch(tmp_path / "plain", "b.JPG", "a.png", "c.depth.png", "notes.txt")
    assert [p.name for p in list_images(tmp_path / "plain")] == ["a.png", "b.JPG"]


def test_folders_without_images(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such image folder"):
        list_images(tmp_path / "nope")
    _touch(tmp_path / "txt", "a.txt", "b.txt", "c.csv")
    with pytest.raises(
        DatasetError, match=r"no image files .* it holds 3 other files \(.csv, .txt\)"
    ):
        list_images(tmp_path / "txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="it is empty"):
        list_images(tmp_path / "empty")


def test_stamps_from_names() -> None:
    stamps, unit = stamps_from_names(["frame-000003.color.png", "frame-000007.color.png"])
    assert stamps.tolist() == [3, 7] and unit == "frame"
    # a name without a number, or numbers that do not increase: the frames' indices
    assert stamps_from_names(["a.png", "b1.png"])[0].tolist() == [0, 1]
    assert stamps_from_names(["x5.png", "y2.png"])[0].tolist() == [0, 1]


def test_stamps_files(tmp_path: Path) -> None:
    names = ["1.png", "2.png", "3.png"]
    f = tmp_path / "s.txt"
    f.write_text(
        "# comment\n\n1305031102.175304 rgb/1.png\n1305031102.2 2.png  # inline\n1305031103 3.png\n"
    )
    stamps, unit = read_stamps_file(f, names)
    assert unit == "us" and stamps.tolist() == [
        1305031102175304,
        1305031102200000,
        1305031103000000,
    ]
    f.write_text("10 1.png\n20 2.png\n30 3.png\n")
    stamps, unit = read_stamps_file(f, names)
    assert unit == "frame" and stamps.tolist() == [10, 20, 30]
    for text, problem in (
        ("10 1.png\n20 2.png\n", r"1 of the 3 frames have no stamp \(the first: '3.png'\)"),
        ("10 1.png\n20 2.png\n30 3.png\n40 4.png\n", "line 4: '4.png' is not one of the 3 frames"),
        ("10 1.png\n20 1.png\n", r"line 2: '1.png' is listed twice \(also on line 1\)"),
        ("10 1.png\n5 2.png\n30 3.png\n", "line 2: stamps must increase along the frames"),
        ("10 1.png extra\n", "line 1: '1.png extra' is not one of the 3 frames"),
        ("10\n", "line 1: expected 'stamp name', got a stamp alone"),
        ("ten 1.png\n", "line 1: timestamp 'ten' is not a number"),
        ("# nothing\n", "no stamps"),
    ):
        f.write_text(text)
        with pytest.raises(FormatError, match=problem) as err:
            read_stamps_file(f, names)
        assert str(err.value).startswith(str(f))
    with pytest.raises(FileNotFoundError, match="--stamps"):
        read_stamps_file(tmp_path / "missing.txt", names)


def test_video_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(5)]
    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 5, (32, 24))
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    got = list(video_frames(path))
    assert [i for i, _ in got] == list(range(5))
    assert all(np.array_equal(a, b) for a, b in zip(frames, [g for _, g in got], strict=True))
    assert len(list(video_frames(path, max_frames=2))) == 2
    source = open_source(video=path, max_frames=3)
    assert source.stamps is None and len(list(source.frames)) == 3
    stamps = tmp_path / "s.txt"
    stamps.write_text("".join(f"{0.5 * i} {i}\n" for i in range(5)))
    source = open_source(video=path, stamps=stamps)
    assert source.stamp_unit == "us" and source.stamps.tolist()[1] == 500000
    assert len(list(source.frames)) == 5
    with pytest.raises(ValueError, match="exactly one of --images, --video, --camera"):
        open_source(video=path, camera=0)
    with pytest.raises(ValueError, match="--max-frames: must be at least 1"):
        open_source(video=path, max_frames=0)
    with pytest.raises(ValueError, match="--stamps: a live camera"):
        open_source(camera=0, stamps=stamps)
