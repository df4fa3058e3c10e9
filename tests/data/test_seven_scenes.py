"""7-Scenes loader: the on-disk quirks, poses read back, and each bad input named."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from geoloc.data import DatasetError, open_scene
from geoloc.data.seven_scenes import read_pose_matrix
from geoloc.geometry import pose_errors, pose_from_translation_quaternion
from tests.data.fixtures import write_7scenes


@pytest.fixture
def chess(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    truth = write_7scenes(tmp_path, "chess", {"seq-01": 6, "seq-02": 5}, train=[1], test=[2])
    return tmp_path, truth


def test_reads_poses_frames_and_splits(chess) -> None:
    root, truth = chess
    text = (root / "chess" / "seq-01" / "frame-000000.pose.txt").read_text()
    assert text.splitlines()[0].endswith("\t") and "e-0" in text  # the real files' format
    scene = open_scene("7scenes", root, "chess")
    assert scene.translation_stats is None
    (train,) = scene.sequences("train")
    (test,) = scene.sequences("test")
    assert (train.name, len(train), test.name, len(test)) == ("seq-01", 6, "seq-02", 5)
    assert train.stamps.tolist() == list(range(6))
    assert train.image_paths[3].name == "frame-000003.color.png"
    expected = pose_from_translation_quaternion(
        torch.from_numpy(truth["seq-01"][:, :3]), torch.from_numpy(truth["seq-01"][:, 3:])
    )
    t_err, r_err = pose_errors(train.poses, expected)
    assert float(t_err.max()) < 1e-6 and float(r_err.max()) < 1e-4
    assert scene.denormalize(train.poses).tensor().dtype == torch.float64


def test_missing_split_file(chess) -> None:
    root, _ = chess
    (root / "chess" / "TestSplit.txt").unlink()
    with pytest.raises(DatasetError, match=r"TestSplit\.txt: split file is missing"):
        open_scene("7scenes", root, "chess").sequences("test")


def test_bad_split_line(chess) -> None:
    root, _ = chess
    (root / "chess" / "TrainSplit.txt").write_text("seq-01\n")
    with pytest.raises(DatasetError, match=r"TrainSplit\.txt: line 1: expected 'sequenceN'"):
        open_scene("7scenes", root, "chess").sequences("train")


def test_missing_sequence_folder(chess) -> None:
    root, _ = chess
    (root / "chess" / "TrainSplit.txt").write_text("sequence1\nsequence7\n")
    with pytest.raises(DatasetError, match=r"seq-07: sequence folder .* does not exist"):
        open_scene("7scenes", root, "chess").sequences("train")


def test_image_without_pose(chess) -> None:
    root, _ = chess
    (root / "chess" / "seq-01" / "frame-000004.pose.txt").unlink()
    with pytest.raises(DatasetError, match=r"frame-000004\.color\.png: has no matching pose\.txt"):
        open_scene("7scenes", root, "chess").sequences("train")


def test_pose_without_image(chess) -> None:
    root, _ = chess
    (root / "chess" / "seq-01" / "frame-000002.color.png").unlink()
    with pytest.raises(DatasetError, match=r"frame-000002\.pose\.txt: has no matching color\.png"):
        open_scene("7scenes", root, "chess").sequences("train")


def test_nan_pose(chess) -> None:
    root, _ = chess
    path = root / "chess" / "seq-01" / "frame-000003.pose.txt"
    lines = path.read_text().splitlines()
    first = lines[0].split("\t")
    first[1] = "nan"
    path.write_text("\n".join(["\t".join(first[:4]) + "\t", *lines[1:]]) + "\n")
    with pytest.raises(DatasetError, match=r"frame-000003\.pose\.txt: .*NaN"):
        open_scene("7scenes", root, "chess").sequences("train")


def test_non_orthonormal_rotation(chess) -> None:
    root, _ = chess
    path = root / "chess" / "seq-01" / "frame-000001.pose.txt"
    T = read_pose_matrix(path)
    T[0, :3] *= 1.003  # off by ~6e-3: beyond the 1e-4 check, within repair range
    path.write_text("\n".join("\t".join(f"{v:.7e}" for v in row) + "\t" for row in T.tolist()))
    with pytest.raises(DatasetError, match=r"frame-000001\.pose\.txt: .*not orthonormal"):
        open_scene("7scenes", root, "chess").sequences("train")
    # The same file is accepted when asked to project slightly-off rotations.
    seq = open_scene("7scenes", root, "chess", orthonormalize=True).sequences("train")[0]
    assert len(seq) == 6


def test_malformed_pose_file(chess) -> None:
    root, _ = chess
    path = root / "chess" / "seq-01" / "frame-000005.pose.txt"
    path.write_text("1\t0\t0\t0\t\n0\t1\t0\t0\t\n")
    with pytest.raises(DatasetError, match=r"frame-000005\.pose\.txt: expected 4 rows of 4"):
        open_scene("7scenes", root, "chess").sequences("train")


def test_missing_scene_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"office: scene folder does not exist"):
        open_scene("7scenes", tmp_path, "office")
    with pytest.raises(ValueError, match="dataset: expected one of"):
        open_scene("scannet", tmp_path, "office")


def test_optional_validation_split(chess) -> None:
    root, _ = chess
    scene = open_scene("7scenes", root, "chess")
    assert not scene.has_split("val")
    with pytest.raises(DatasetError, match="has no val split"):
        scene.sequences("val")
    shutil.copytree(root / "chess" / "seq-02", root / "chess" / "seq-03")
    (root / "chess" / "ValSplit.txt").write_text("sequence3\n")
    scene = open_scene("7scenes", root, "chess")
    assert scene.has_split("val") and [s.name for s in scene.sequences("val")] == ["seq-03"]
    with pytest.raises(ValueError, match="split: expected"):
        scene.sequences("validation")
