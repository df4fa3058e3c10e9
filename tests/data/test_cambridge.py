"""Cambridge Landmarks: header lines, w-first NVM world-to-camera quaternions, the option."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from geoloc.data import DatasetError, open_scene
from geoloc.geometry import (
    consecutive_relative_poses,
    pose_errors,
    pose_from_translation_quaternion,
)
from tests.data.fixtures import write_cambridge


@pytest.fixture
def kings(tmp_path: Path):
    truth = write_cambridge(tmp_path, "KingsCollege", {"seq1": 6, "seq4": 5}, {"seq2": 7})
    return tmp_path, truth


def _truth_pose(array):
    return pose_from_translation_quaternion(
        torch.from_numpy(array[:, :3]), torch.from_numpy(array[:, 3:])
    )


def test_world_to_camera_reading_recovers_camera_to_world(kings) -> None:
    root, truth = kings
    scene = open_scene("cambridge", root, "KingsCollege", normalize_translation=False)
    seqs = scene.sequences("train")
    assert [s.name for s in seqs] == ["seq1", "seq4"]
    assert seqs[0].stamps.tolist() == [1, 2, 3, 4, 5, 6]
    t_err, r_err = pose_errors(seqs[0].poses, _truth_pose(truth["seq1"]))
    assert float(t_err.max()) < 1e-5 and float(r_err.max()) < 1e-5


def test_camera_to_world_option_reads_the_inverse_rotation(kings) -> None:
    root, truth = kings
    scene = open_scene("cambridge", root, "KingsCollege", quaternion="camera_to_world")
    seq = scene.sequences("test")[0]
    _, r_err = pose_errors(scene.denormalize(seq.poses), _truth_pose(truth["seq2"]))
    assert float(r_err.min()) > 1.0  # not the stored orientation: the other reading
    with pytest.raises(ValueError, match="quaternion: expected"):
        open_scene("cambridge", root, "KingsCollege", quaternion="wxyz")


def test_translation_normalization_round_trip(kings) -> None:
    root, truth = kings
    scene = open_scene("cambridge", root, "KingsCollege")
    mean, std = scene.translation_stats
    train_t = torch.cat([torch.from_numpy(truth[n][:, :3]) for n in ("seq1", "seq4")])
    torch.testing.assert_close(mean, train_t.mean(0), atol=1e-5, rtol=0)
    # One spread for all axes (the default): the RMS of the per-axis population stds.
    iso = train_t.double().var(0, unbiased=False).mean().sqrt()
    torch.testing.assert_close(std, iso.expand(3), atol=1e-5, rtol=0)
    seq = scene.sequences("test")[0]
    expected = (torch.from_numpy(truth["seq2"][:, :3]) - mean) / std
    torch.testing.assert_close(seq.poses.tensor()[:, :3], expected, atol=1e-5, rtol=0)
    t_err, _ = pose_errors(scene.denormalize(seq.poses), _truth_pose(truth["seq2"]))
    assert float(t_err.max()) < 1e-5
    assert (scene.cache_dir / "translation_stats.json").is_file()
    # A second opening reads the cached numbers.
    again = open_scene("cambridge", root, "KingsCollege").translation_stats
    torch.testing.assert_close(again[1], std)


def test_edited_poses_are_not_served_from_the_cache(kings, tmp_path) -> None:
    root, _ = kings
    cache = tmp_path / "cache"
    before = open_scene("cambridge", root, "KingsCollege", cache_dir=cache).translation_stats
    split = root / "KingsCollege" / "dataset_train.txt"
    lines = split.read_text().splitlines()
    fields = lines[3].split()
    fields[1] = str(float(fields[1]) + 50.0)  # move one training camera 50 m along x
    split.write_text("\n".join([*lines[:3], " ".join(fields), *lines[4:]]) + "\n")
    after = open_scene("cambridge", root, "KingsCollege", cache_dir=cache).translation_stats
    assert float(after[0][0] - before[0][0]) > 1.0


def test_isotropic_scale_keeps_relative_poses_rigid(kings, tmp_path) -> None:
    root, _ = kings
    iso = open_scene("cambridge", root, "KingsCollege", cache_dir=tmp_path / "a")
    per_axis = open_scene(
        "cambridge", root, "KingsCollege", translation_scale="per_axis", cache_dir=tmp_path / "a"
    )
    raw = iso.raw_sequences("test")[0].poses.double()
    metric = consecutive_relative_poses(raw).tensor()
    for scene, rigid in ((iso, True), (per_axis, False)):
        rel = consecutive_relative_poses(scene.sequences("test")[0].poses.double()).tensor()
        torch.testing.assert_close(rel[:, 3:], metric[:, 3:], atol=1e-9, rtol=0)
        # Rigid scaling: every relative translation shrinks by the same factor, 1 / std.
        ratio = rel[:, :3].norm(dim=1) / metric[:, :3].norm(dim=1)
        spread = float(ratio.max() - ratio.min())
        assert (spread < 1e-9) is rigid, spread
    train_t = torch.cat([s.poses.tensor()[:, :3] for s in iso.raw_sequences("train")]).double()
    torch.testing.assert_close(per_axis.translation_stats[1], train_t.std(0))
    assert not torch.allclose(per_axis.translation_stats[1], iso.translation_stats[1])
    with pytest.raises(ValueError, match="translation_scale: expected 'isotropic' or 'per_axis'"):
        open_scene("cambridge", root, "KingsCollege", translation_scale="unit")


def test_header_is_three_lines(kings) -> None:
    root, _ = kings
    path = root / "KingsCollege" / "dataset_train.txt"
    lines = path.read_text().splitlines()
    # One header line too few: the first pose line is taken as header, and its image is caught.
    path.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(DatasetError, match=r"seq1/frame00001\.png: image without a pose"):
        open_scene("cambridge", root, "KingsCollege").sequences("train")
    # One too many: the extra header line is read as a pose line.
    path.write_text("\n".join([*lines[:3], lines[1], *lines[3:]]) + "\n")
    with pytest.raises(
        DatasetError, match=r"dataset_train\.txt: line 4: expected 'IMAGE X Y Z W P Q R'"
    ):
        open_scene("cambridge", root, "KingsCollege").sequences("train")


def test_missing_image_and_unposed_image(kings) -> None:
    root, _ = kings
    (root / "KingsCollege" / "seq1" / "frame00003.png").unlink()
    with pytest.raises(DatasetError, match=r"seq1/frame00003\.png: image listed with a pose"):
        open_scene("cambridge", root, "KingsCollege").sequences("train")


def test_image_without_pose(kings) -> None:
    root, _ = kings
    extra = root / "KingsCollege" / "seq4" / "frame00099.png"
    extra.write_bytes((root / "KingsCollege" / "seq4" / "frame00001.png").read_bytes())
    with pytest.raises(DatasetError, match=r"frame00099\.png: image without a pose"):
        open_scene("cambridge", root, "KingsCollege").sequences("train")


def test_nan_and_duplicate_lines(kings) -> None:
    root, _ = kings
    path = root / "KingsCollege" / "dataset_test.txt"
    lines = path.read_text().splitlines()
    parts = lines[4].split()
    parts[2] = "nan"
    path.write_text("\n".join([*lines[:4], " ".join(parts), *lines[5:]]) + "\n")
    with pytest.raises(DatasetError, match=r"dataset_test\.txt: line 5 .*NaN"):
        open_scene("cambridge", root, "KingsCollege").sequences("test")
    path.write_text("\n".join([*lines, lines[3]]) + "\n")
    with pytest.raises(DatasetError, match=r"dataset_test\.txt: .*duplicate timestamps"):
        open_scene("cambridge", root, "KingsCollege").sequences("test")


def test_missing_split_file(kings) -> None:
    root, _ = kings
    (root / "KingsCollege" / "dataset_test.txt").unlink()
    with pytest.raises(DatasetError, match=r"dataset_test\.txt: split file is missing"):
        open_scene("cambridge", root, "KingsCollege").sequences("test")
