"""RobotCar: prepare (demosaic, resize, INS ground truth, resume) and the prepared loader."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoloc.cli import main
from geoloc.data import DatasetError, open_scene, prepare_robotcar
from geoloc.data.images import read_image
from geoloc.data.robotcar import ROBOTCAR_SPLITS, prepared_dir
from geoloc.geometry import pose_errors
from geoloc.geometry.euler import pose_from_xyz_rpy
from tests.data.fixtures import write_robotcar

DATE = "2014-06-26-08-53-56"
TEST = "2014-06-23-15-41-25"  # a test traverse these tests never read
SIZE = 32


def _expected_pose(info: dict, stamps: list[int]):
    """Ground truth of the fixture: position and yaw linear in time, roll and pitch fixed."""
    ins_t, ned, rpy = info["ins"]
    q = np.asarray(stamps, dtype=np.float64)
    t = np.stack([np.interp(q, ins_t, ned[:, k]) for k in range(3)], 1)
    angles = np.stack([np.interp(q, ins_t, rpy[:, k]) for k in range(3)], 1)
    return pose_from_xyz_rpy(torch.from_numpy(t), torch.from_numpy(angles))


def test_prepare_drops_bad_ins_rows_and_interpolates(tmp_path: Path) -> None:
    info = write_robotcar(tmp_path, DATE, 8, bad_rows=(3,))
    report = prepare_robotcar(tmp_path, [DATE], size=SIZE)["dates"][DATE]
    assert report["ins_rows_not_good"] == 1
    assert report["frames_prepared"] == 8 and report["excluded"] == 0
    assert report["image_size"] == [42, 32]
    scene = open_scene("robotcar", tmp_path, "x", size=SIZE, train_dates=[DATE], test_dates=[TEST])
    (seq,) = scene.raw_sequences("train")
    assert seq.stamps.tolist() == info["stamps"] and seq.stamp_unit == "us"
    t_err, r_err = pose_errors(seq.poses, _expected_pose(info, info["stamps"]))
    # poses.txt keeps 6 decimals of UTM metres and 9 of the quaternion.
    assert float(t_err.max()) < 2e-6 and float(r_err.max()) < 1e-5
    assert float(seq.poses.tensor()[0, 0]) == pytest.approx(5_735_000.0, abs=1e-6)


def test_prepared_images_are_demosaiced_and_resized(tmp_path: Path) -> None:
    info = write_robotcar(tmp_path, DATE, 3)
    prepare_robotcar(tmp_path, [DATE], size=SIZE)
    stamp = info["stamps"][1]
    cached = read_image(prepared_dir(tmp_path, DATE) / f"centre_{SIZE}" / f"{stamp}.png")
    expected = cv2.resize(info["images"][stamp], (42, 32), interpolation=cv2.INTER_AREA)
    assert cached.shape == (32, 42, 3)
    # Demosaicing loses some detail, but a red/blue swap would be far off.
    assert np.abs(cached.astype(int) - expected.astype(int)).mean() < 4


def test_frames_outside_good_ins_are_reported(tmp_path: Path) -> None:
    # INS starts 100 ms after the first image: frames at 0 and 62.5 ms have no ground truth;
    # rows 10..15 (300..400 ms) are bad, leaving a 140 ms hole over the images at 312.5 and 375 ms.
    info = write_robotcar(tmp_path, DATE, 10, ins_start_us=100_000, bad_rows=tuple(range(10, 16)))
    out = prepare_robotcar(tmp_path, [DATE], size=SIZE)["dates"][DATE]
    assert out["excluded"] == 4 and out["frames_prepared"] == 6
    saved = json.loads((prepared_dir(tmp_path, DATE) / "report.json").read_text())
    reasons = {e["timestamp"]: e["reason"] for e in saved["excluded_frames"]}
    s = info["stamps"]
    assert set(reasons) == {s[0], s[1], s[5], s[6]}
    assert "outside" in reasons[s[0]] and "gap" in reasons[s[5]]
    scene = open_scene("robotcar", tmp_path, "x", size=SIZE, train_dates=[DATE], test_dates=[TEST])
    assert len(scene.raw_sequences("train")[0]) == 6


def test_prepare_resumes_and_redoes_corrupt_files(tmp_path: Path) -> None:
    info = write_robotcar(tmp_path, DATE, 5)
    prepare_robotcar(tmp_path, [DATE], size=SIZE)
    again = prepare_robotcar(tmp_path, [DATE], size=SIZE)["dates"][DATE]
    assert (again["reused"], again["written"], again["redone"]) == (5, 0, 0)
    cache = prepared_dir(tmp_path, DATE) / f"centre_{SIZE}"
    broken = cache / f"{info['stamps'][2]}.png"
    broken.write_bytes(broken.read_bytes()[:50])
    (cache / f"{info['stamps'][4]}.png").unlink()
    (cache / f".{info['stamps'][4]}.png.0123456789ab.tmp").write_bytes(b"killed mid-write")
    third = prepare_robotcar(tmp_path, [DATE], size=SIZE)["dates"][DATE]
    assert (third["reused"], third["written"], third["redone"]) == (3, 1, 1)
    assert read_image(broken).shape == (32, 42, 3)
    assert not list(cache.glob(".*"))  # no temporary files left behind


def test_missing_raw_image_names_file_and_chunk(tmp_path: Path) -> None:
    info = write_robotcar(tmp_path, DATE, 6)
    (tmp_path / DATE / "stereo" / "centre" / f"{info['stamps'][4]}.png").unlink()
    with pytest.raises(
        DatasetError,
        match=rf"{info['stamps'][4]}\.png: image listed in stereo\.timestamps is missing .*chunk\(s\) \[2\]",
    ):
        prepare_robotcar(tmp_path, [DATE], size=SIZE)


def test_duplicate_stereo_timestamp(tmp_path: Path) -> None:
    write_robotcar(tmp_path, DATE, 4)
    path = tmp_path / DATE / "stereo.timestamps"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, lines[1]]) + "\n")
    with pytest.raises(DatasetError, match=r"stereo\.timestamps: line 5: duplicate timestamp"):
        prepare_robotcar(tmp_path, [DATE], size=SIZE)


def test_ins_file_errors(tmp_path: Path) -> None:
    write_robotcar(tmp_path, DATE, 4)
    path = tmp_path / DATE / "gps" / "ins.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0].replace("northing", "north"), *lines[1:]]) + "\n")
    with pytest.raises(DatasetError, match=r"ins\.csv: header lacks column\(s\) \['northing'\]"):
        prepare_robotcar(tmp_path, [DATE], size=SIZE)
    fields = lines[2].split(",")
    fields[5] = "nan"
    path.write_text("\n".join([lines[0], lines[1], ",".join(fields), *lines[3:]]) + "\n")
    with pytest.raises(DatasetError, match=r"ins\.csv: INS row at time \d+ has NaN"):
        prepare_robotcar(tmp_path, [DATE], size=SIZE)


def test_loader_needs_prepared_data_and_normalizes(tmp_path: Path) -> None:
    train, test = ROBOTCAR_SPLITS["loop"]
    infos = {d: write_robotcar(tmp_path, d, 7, seed=i) for i, d in enumerate([*train, *test])}
    with pytest.raises(
        DatasetError, match=r"geoloc: traverse not prepared .*geoloc prepare robotcar"
    ):
        open_scene("robotcar", tmp_path, "loop", size=SIZE).sequences("train")
    assert main(["prepare", "robotcar", "--root", str(tmp_path), "--size", str(SIZE)]) == 0
    scene = open_scene("robotcar", tmp_path, "LOOP", size=SIZE)
    assert [s.name for s in scene.sequences("test")] == test
    mean, _ = scene.translation_stats
    raw = torch.cat([s.poses.tensor()[:, :3] for s in scene.raw_sequences("train")])
    torch.testing.assert_close(mean, raw.mean(0))
    normed = scene.sequences("test")[1]
    assert float(normed.poses.tensor()[:, :2].abs().max()) < 10  # z-scored, not UTM
    back = scene.denormalize(normed.poses)
    assert back.tensor().dtype == torch.float64
    t_err, _ = pose_errors(back, _expected_pose(infos[test[1]], infos[test[1]]["stamps"]))
    assert float(t_err.max()) < 1e-5
    with pytest.raises(ValueError, match="scene: expected one of"):
        open_scene("robotcar", tmp_path, "loop9")


def test_cli_prepare_prints_report(tmp_path: Path, capsys) -> None:
    write_robotcar(tmp_path, DATE, 3)
    assert (
        main(["prepare", "robotcar", "--root", str(tmp_path), "--date", DATE, "--size", "32"]) == 0
    )
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["dates"][DATE]["frames_prepared"] == 3
    assert (
        main(["prepare", "robotcar", "--root", str(tmp_path), "--date", "2099-01-01-00-00-00"]) == 1
    )
    assert "2099-01-01-00-00-00: traverse folder does not exist" in capsys.readouterr().err
