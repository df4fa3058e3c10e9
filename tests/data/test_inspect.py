"""``geoloc inspect``: the JSON summary, and a non-zero exit naming the file for each bad input."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from geoloc.cli import main
from tests.data.fixtures import write_7scenes, write_cambridge, write_robotcar, write_tum


def _inspect(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["inspect", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_summary_7scenes(tmp_path: Path, capsys) -> None:
    write_7scenes(
        tmp_path, "chess", {"seq-01": 8, "seq-02": 7, "seq-03": 9}, train=[1, 3], test=[2]
    )
    code, out, err = _inspect(
        capsys, "--dataset", "7scenes", "--root", str(tmp_path), "--scene", "chess"
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["frames"] == {"train": 17, "test": 7}
    assert [s["name"] for s in summary["sequences"]["train"]] == ["seq-01", "seq-03"]
    assert summary["image_size"] == {"width": 32, "height": 24}
    assert 0.01 < summary["median_motion"]["translation_m"] < 0.2
    assert 0.5 < summary["median_motion"]["rotation_deg"] < 6
    lo, hi = summary["pose_extent_m"]["min"], summary["pose_extent_m"]["max"]
    assert all(a < b for a, b in zip(lo, hi, strict=True))
    assert summary["translation_stats"] is None


@pytest.mark.parametrize("dataset", ["cambridge", "tum", "robotcar"])
def test_summary_other_formats(tmp_path: Path, capsys, dataset: str) -> None:
    if dataset == "cambridge":
        write_cambridge(tmp_path, "Shop", {"seq1": 7}, {"seq3": 7})
        scene = "Shop"
    elif dataset == "tum":
        write_tum(tmp_path, "desk", {"a": 7, "b": 8}, train=["a"], test=["b"])
        scene = "desk"
    else:
        from geoloc.data import prepare_robotcar
        from geoloc.data.robotcar import ROBOTCAR_SPLITS

        train, test = ROBOTCAR_SPLITS["full1"]
        for i, d in enumerate([*train, *test]):
            write_robotcar(tmp_path, d, 7, seed=i)
        prepare_robotcar(tmp_path, size=256)
        scene = "full1"
    code, out, err = _inspect(
        capsys, "--dataset", dataset, "--root", str(tmp_path), "--scene", scene
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["frames"]["train"] >= 7 and summary["frames"]["test"] >= 7
    assert summary["translation_stats"] is not None
    if dataset == "robotcar":  # metres in UTM, not normalized units
        assert summary["pose_extent_m"]["min"][0] == pytest.approx(5_735_000.0)
        assert summary["image_size"] == {"width": 341, "height": 256}


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[:-20])


def _garbage(p: Path) -> None:
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 200 + b"\x00\x00\x00\x00IEND\xaeB`\x82")


def _edit_pose(p: Path, row: int, col: int, value: Callable[[float], str]) -> None:
    rows = [line.split() for line in p.read_text().splitlines()]
    rows[row][col] = value(float(rows[row][col]))
    p.write_text("\n".join("\t".join(r) + "\t" for r in rows) + "\n")


def _nan_pose(p: Path) -> None:
    _edit_pose(p, 1, 2, lambda v: "nan")


def _skew_pose(p: Path) -> None:
    _edit_pose(p, 0, 1, lambda v: f"{v + 0.2:.7e}")


def _other_size(p: Path) -> None:
    assert cv2.imwrite(str(p), np.zeros((20, 30, 3), np.uint8))


SEQ = "chess/seq-01"
CASES: list[tuple[str, Callable[[Path], None], str, str]] = [
    (
        "missing split file",
        lambda r: (r / "chess/TrainSplit.txt").unlink(),
        "chess/TrainSplit.txt",
        "split file is missing",
    ),
    (
        "missing sequence",
        lambda r: (r / "chess/TestSplit.txt").write_text("sequence4\n"),
        "chess/seq-04",
        "does not exist",
    ),
    (
        "image without pose",
        lambda r: (r / SEQ / "frame-000003.pose.txt").unlink(),
        f"{SEQ}/frame-000003.color.png",
        "no matching pose.txt",
    ),
    (
        "pose without image",
        lambda r: (r / SEQ / "frame-000005.color.png").unlink(),
        f"{SEQ}/frame-000005.pose.txt",
        "no matching color.png",
    ),
    (
        "truncated image",
        lambda r: _truncate(r / SEQ / "frame-000004.color.png"),
        f"{SEQ}/frame-000004.color.png",
        "truncated PNG",
    ),
    (
        "unreadable image",
        lambda r: (r / SEQ / "frame-000002.color.png").write_bytes(b"hello"),
        f"{SEQ}/frame-000002.color.png",
        "not a PNG",
    ),
    (
        "corrupt header",
        lambda r: _garbage(r / SEQ / "frame-000001.color.png"),
        f"{SEQ}/frame-000001.color.png",
        "corrupt PNG header",
    ),
    (
        "NaN pose",
        lambda r: _nan_pose(r / SEQ / "frame-000006.pose.txt"),
        f"{SEQ}/frame-000006.pose.txt",
        "NaN",
    ),
    (
        "non-orthonormal",
        lambda r: _skew_pose(r / SEQ / "frame-000007.pose.txt"),
        f"{SEQ}/frame-000007.pose.txt",
        "not orthonormal",
    ),
    (
        "mixed sizes",
        lambda r: _other_size(r / SEQ / "frame-000006.color.png"),
        f"{SEQ}/frame-000006.color.png",
        "image is 30x20",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_inputs_exit_nonzero_naming_the_file(tmp_path: Path, capsys, case) -> None:
    _, corrupt, path, problem = case
    write_7scenes(tmp_path, "chess", {"seq-01": 8, "seq-02": 8}, train=[1], test=[2])
    corrupt(tmp_path)
    code, out, err = _inspect(
        capsys, "--dataset", "7scenes", "--root", str(tmp_path), "--scene", "chess"
    )
    assert code == 1 and out == ""
    assert err.startswith("geoloc inspect: error: ")
    assert str(tmp_path / path) in err and problem in err


def test_clip_longer_than_a_sequence(tmp_path: Path, capsys) -> None:
    write_7scenes(tmp_path, "chess", {"seq-01": 8, "seq-02": 5}, train=[1], test=[2])
    code, _, err = _inspect(
        capsys, "--dataset", "7scenes", "--root", str(tmp_path), "--scene", "chess", "--steps", "6"
    )
    assert code == 1
    assert str(tmp_path / "chess" / "seq-02") in err and "5 frames, fewer than a clip of 6" in err


def test_duplicate_timestamps(tmp_path: Path, capsys) -> None:
    write_tum(tmp_path, "desk", {"a": 7, "b": 7}, train=["a"], test=["b"])
    pose_file = tmp_path / "desk" / "b" / "poses.txt"
    lines = pose_file.read_text().splitlines()
    pose_file.write_text("\n".join([*lines, lines[-1]]) + "\n")
    code, _, err = _inspect(capsys, "--dataset", "tum", "--root", str(tmp_path), "--scene", "desk")
    assert code == 1 and str(pose_file) in err and "duplicate timestamp" in err
