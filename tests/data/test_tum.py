"""TUM-format sequences: images matched to poses.txt lines by exact timestamp."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from geoloc.data import DatasetError, open_scene
from geoloc.geometry import pose_errors, pose_from_translation_quaternion
from tests.data.fixtures import write_tum


@pytest.fixture
def office(tmp_path: Path):
    truth = write_tum(tmp_path, "office", {"a": 6, "b": 5}, train=["a"], test=["b"])
    return tmp_path, truth


def test_reads_and_matches(office) -> None:
    root, truth = office
    scene = open_scene("tum", root, "office", normalize_translation=False)
    (seq,) = scene.sequences("train")
    assert seq.stamp_unit == "us"
    assert seq.image_paths[0].name == "1305031102.175304.png"
    assert int(seq.stamps[1] - seq.stamps[0]) == 33_333
    expected = pose_from_translation_quaternion(
        torch.from_numpy(truth["a"][:, :3]), torch.from_numpy(truth["a"][:, 3:])
    )
    t_err, r_err = pose_errors(seq.poses, expected)
    assert float(t_err.max()) < 1e-8 and float(r_err.max()) < 1e-5


def test_image_without_pose(office) -> None:
    root, _ = office
    path = root / "office" / "a" / "poses.txt"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(DatasetError, match=r"a/\d+\.\d+\.png: image without a pose in poses\.txt"):
        open_scene("tum", root, "office").sequences("train")


def test_pose_without_image(office) -> None:
    root, _ = office
    images = sorted((root / "office" / "b").glob("*.png"))
    images[2].unlink()
    with pytest.raises(DatasetError, match=r"b/poses\.txt: pose without an image"):
        open_scene("tum", root, "office").sequences("test")


def test_duplicate_timestamp(office) -> None:
    root, _ = office
    path = root / "office" / "a" / "poses.txt"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, lines[2]]) + "\n")
    with pytest.raises(DatasetError, match=r"a/poses\.txt: line 8: duplicate timestamp"):
        open_scene("tum", root, "office").sequences("train")


def test_bad_quaternion_and_missing_sequence(office) -> None:
    root, _ = office
    path = root / "office" / "b" / "poses.txt"
    lines = path.read_text().splitlines()
    stamp = lines[1].split()[0]
    lines[1] = f"{stamp} 0 0 0 0 0 0 0"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"b/poses\.txt: .*zero norm"):
        open_scene("tum", root, "office").sequences("test")
    (root / "office" / "test.txt").write_text("c\nb\n")
    with pytest.raises(DatasetError, match=r"office/c: sequence folder"):
        open_scene("tum", root, "office").sequences("test")


def test_pose_lines_follow_the_shared_tum_rules(office) -> None:
    root, _ = office
    path = root / "office" / "a" / "poses.txt"
    lines = path.read_text().splitlines()
    stamp, rest = lines[1].split(" ", 1)
    lines[1] = f"{stamp}000 {rest}  # the same microsecond, nine decimals"
    path.write_text("\n".join(lines) + "\n")
    (seq,) = open_scene("tum", root, "office", normalize_translation=False).sequences("train")
    assert len(seq) == 6
    lines[3] = lines[3] + " 0"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"a/poses\.txt: line 4: expected 8 fields"):
        open_scene("tum", root, "office").sequences("train")
