"""Frame sources a careless user gives: truncated or damaged videos, dangling links, negative
camera indices, names with spaces, images with bytes after their end marker."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from geoloc import Relocalizer
from geoloc.cli import main
from geoloc.data.errors import DatasetError
from geoloc.localize.frames import (
    DamagedFrame,
    list_images,
    open_source,
    read_stamps_file,
    video_frames,
)


def _video(path: Path, count: int = 30, codec: str = "FFV1") -> Path:
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 10, (64, 48))
    for _ in range(count):
        writer.write(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    writer.release()
    return path


def _localize(run: Path, out: Path, *args: str) -> int:
    return main(["localize", "--checkpoint", str(run), "--out", str(out), *args])


def test_a_truncated_video_is_an_error_that_says_how_far_it_got(tmp_path, lsg_run, capsys) -> None:
    whole = _video(tmp_path / "whole.avi")
    cut = tmp_path / "cut.avi"
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"cut\.avi: the video ended after \d+ of the 30 frames"):
        list(video_frames(cut))
    assert len(list(video_frames(whole))) == 30
    for extra in ([], ["--stream"]):
        rc = _localize(lsg_run, tmp_path / "o", "--video", str(cut), *extra)
        err = capsys.readouterr().err
        assert rc == 1 and "the video ended after" in err and "--max-frames" in err
        assert not (tmp_path / "o").exists()


def test_a_damaged_video_frame_is_a_failed_frame(tmp_path, lsg_run) -> None:
    whole = _video(tmp_path / "whole.avi")
    damaged = tmp_path / "damaged.avi"
    data = bytearray(whole.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 200] = bytes(200)
    damaged.write_bytes(bytes(data))
    frames = list(video_frames(damaged))
    bad = [i for i, f in frames if isinstance(f, DamagedFrame)]
    assert len(frames) == 30 and len(bad) == 1, bad
    assert "damaged" in str(frames[bad[0]][1]) and str(damaged) in str(frames[bad[0]][1])
    out = tmp_path / "s"
    assert _localize(lsg_run, out, "--video", str(damaged), "--stream") == 0
    records = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 30 and [r["index"] for r in records if r["pose"] is None] == bad
    assert "damaged" in records[bad[0]]["error"]
    assert _localize(lsg_run, tmp_path / "o", "--video", str(damaged)) == 1
    assert not (tmp_path / "o").exists()


def test_a_negative_camera_index_is_refused(lsg_run, tmp_path, capsys) -> None:
    with pytest.raises(ValueError, match=r"--camera -1: .*0 or more"):
        open_source(camera=-1)
    assert _localize(lsg_run, tmp_path / "o", "--camera", "-1", "--stream") == 1
    assert "--camera -1" in capsys.readouterr().err


def test_dangling_links_are_failed_frames(lsg_run, sequence_dir, tmp_path) -> None:
    folder = shutil.copytree(sequence_dir, tmp_path / "seq")
    gone = folder / "frame-000004.color.png"
    gone.unlink()
    os.symlink(tmp_path / "nowhere.png", gone)
    assert gone in list_images(folder)
    out = tmp_path / "s"
    assert _localize(lsg_run, out, "--images", str(folder), "--stream") == 0
    records = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 14 and records[4]["pose"] is None
    assert "a link to" in records[4]["error"] and "nowhere.png" in records[4]["error"]
    with pytest.raises(DatasetError, match=r"frame-000004.color.png: .*a link to"):
        Relocalizer.from_checkpoint(lsg_run).localize(list_images(folder))


def test_names_with_spaces_in_a_stamps_file(tmp_path) -> None:
    f = tmp_path / "s.txt"
    f.write_text("1.5 my frame 1.png\n2.5   my frame 2.png  # a comment\n")
    stamps, unit = read_stamps_file(f, ["my frame 1.png", "my frame 2.png"])
    assert unit == "us" and stamps.tolist() == [1_500_000, 2_500_000]


def test_max_frames_with_a_full_stamps_file(sequence_dir, tmp_path) -> None:
    names = [p.name for p in list_images(sequence_dir)]
    f = tmp_path / "s.txt"
    f.write_text("".join(f"{10 + i} {n}\n" for i, n in enumerate(names)))
    source = open_source(images=sequence_dir, stamps=f, max_frames=3)
    assert source.stamps.tolist() == [10, 11, 12] and len(list(source.frames)) == 3


def test_out_in_the_images_folder_is_refused(lsg_run, sequence_dir, tmp_path, capsys) -> None:
    folder = shutil.copytree(sequence_dir, tmp_path / "seq")
    before = sorted(p.name for p in folder.iterdir())
    for out in (folder, folder / "loc", folder / "a" / "b"):
        assert _localize(lsg_run, out, "--images", str(folder)) == 1
        assert "inside the --images folder" in capsys.readouterr().err
    assert sorted(p.name for p in folder.iterdir()) == before
