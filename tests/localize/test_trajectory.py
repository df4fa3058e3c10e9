"""Writing localized frames: TUM and JSON lines that agree, nothing when nothing worked."""

from __future__ import annotations

import json
from pathlib import Path

import pypose as pp
import pytest
import torch

from geoloc.io import read_tum
from geoloc.localize import FramePose, Trajectory, TrajectoryWriter


def _frame(i: int, ok: bool = True, seconds: bool = False) -> FramePose:
    pose = pp.SE3(torch.tensor([0.01 * i, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
    stamp = i + 5e-6 if seconds else i
    return FramePose(i, stamp, f"f{i}.png", pose if ok else None, error=None if ok else "bad")


def test_many_frames_as_they_come(tmp_path: Path) -> None:
    with TrajectoryWriter(tmp_path / "out", "us", mode="stream") as writer:
        for i in range(2100):  # past the first buffer of 1024
            writer.add(_frame(i, ok=i != 7, seconds=True))
    stamps, poses = read_tum(tmp_path / "out" / "trajectory.txt", stamp_unit="us")
    assert len(stamps) == 2099 and 7_000_005 not in stamps.tolist()
    assert stamps[-1] == 2_099_000_005 and float(poses.tensor()[-1, 0]) == pytest.approx(20.99)
    lines = (tmp_path / "out" / "frames.jsonl").read_text().splitlines()
    assert len(lines) == 2100
    assert json.loads(lines[7])["pose"] is None and json.loads(lines[7])["error"] == "bad"
    assert json.loads(lines[8])["stamp"] == 8.000005  # seconds, as given
    assert (tmp_path / "out" / "trajectory.png").is_file()


def test_nothing_is_written_when_it_fails(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no frame could be localized"):
        Trajectory([_frame(0, ok=False)], "frame", "stream").write(tmp_path / "a")
    assert not (tmp_path / "a").exists()
    with pytest.raises(RuntimeError, match="boom"), TrajectoryWriter(tmp_path / "b", "frame") as w:
        w.add(_frame(0))
        raise RuntimeError("boom")
    assert not (tmp_path / "b").exists()
    (tmp_path / "c").mkdir()
    with pytest.raises(ValueError, match="occurs more than once"):
        Trajectory([_frame(1), _frame(1)], "frame", "offline").write(tmp_path / "c", plot=False)
    assert list((tmp_path / "c").iterdir()) == []
