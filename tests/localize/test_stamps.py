"""Stamps as given: integers or float seconds, compared exactly, written as they were."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from geoloc import Relocalizer
from geoloc.data.images import read_image
from geoloc.io import FormatError
from geoloc.localize import Trajectory
from geoloc.localize.frames import list_images, read_stamps_file
from geoloc.localize.stamps import as_stamp, stamp_key


def _frames(sequence_dir: Path, n: int) -> list[np.ndarray]:
    return [read_image(p) for p in list_images(sequence_dir)[:n]]


def test_float_stamps_are_kept_and_written_as_given(lsg_run, sequence_dir, tmp_path) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir, 4)
    session = reloc.stream()
    got = [session.push(f, s) for f, s in zip(frames, [0.1, 0.2, 1.5, 1.75], strict=True)]
    assert [f.stamp for f in got] == [0.1, 0.2, 1.5, 1.75]
    Trajectory(got, "us", "stream").write(tmp_path / "o", plot=False)
    lines = (tmp_path / "o" / "trajectory.txt").read_text().splitlines()
    assert [x.split()[0] for x in lines if not x.startswith("#")] == [
        "0.100000",
        "0.200000",
        "1.500000",
        "1.750000",
    ]
    assert "# stamps: seconds as given, written to the microsecond" in lines
    records = [json.loads(x) for x in (tmp_path / "o" / "frames.jsonl").read_text().splitlines()]
    assert [r["stamp"] for r in records] == [0.1, 0.2, 1.5, 1.75]
    offline = reloc.localize(frames, [3, 5, 8, 13])
    offline.write(tmp_path / "i", plot=False)
    text = (tmp_path / "i" / "trajectory.txt").read_text()
    assert "# stamps: integers, as given" in text
    # integers stay integers, offline as in a stream
    assert [f.stamp for f in offline.frames] == [3, 5, 8, 13]
    seconds = reloc.localize(frames, [0.25, 0.5, 0.75, 1.0])
    assert [f.stamp for f in seconds.frames] == [0.25, 0.5, 0.75, 1.0]
    assert seconds.stamp_unit == "us"


def test_stamps_are_compared_exactly_and_printed_exactly(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frame = _frames(sequence_dir, 1)[0]
    session = reloc.stream()
    session.push(frame, 1.0000001)
    with pytest.raises(ValueError, match=r"stamp 1\.0000002 .*1\.0000001.*microsecond"):
        session.push(frame, 1.0000002)
    with pytest.raises(ValueError, match=r"stamp 1\.0000001 after 1\.0000001: stamps must inc"):
        session.push(frame, 1.0000001)
    assert session.push(frame, 1.000002).ok
    ints = reloc.stream()
    ints.push(frame, 2)
    with pytest.raises(ValueError, match=r"stamp 2\.5: .*integers"):
        ints.push(frame, 2.5)


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        (2**70, "out of range"),
        (-(2**70), "out of range"),
        (1e14, "out of range"),
        (float("nan"), "not finite"),
        (float("inf"), "not finite"),
        (True, "a number"),
        ("1.5", "a number"),
    ],
)
def test_stamps_out_of_range_are_refused_at_push(lsg_run, sequence_dir, value, problem) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    session = reloc.stream()
    with pytest.raises(ValueError, match=problem):
        session.push(_frames(sequence_dir, 1)[0], value)
    assert session.frames == 0  # nothing counted


def test_keys() -> None:
    assert as_stamp(np.int64(7), "stamp") == 7 and isinstance(as_stamp(np.int64(7), "s"), int)
    assert as_stamp(np.float32(0.5), "stamp") == 0.5
    assert stamp_key(1305031102.175304, "us") == 1305031102175304
    assert stamp_key(0.1, "us") == 100000 and stamp_key(12, "frame") == 12
    assert stamp_key(3, "us") == 3_000_000


def test_a_stamps_file_whose_stamps_meet_at_the_microsecond(tmp_path) -> None:
    f = tmp_path / "s.txt"
    f.write_text("1.0000001 a.png\n1.0000002 b.png\n")
    with pytest.raises(FormatError, match=r"1\.0000001 and 1\.0000002 .*same microsecond"):
        read_stamps_file(f, ["a.png", "b.png"])
