"""The synthetic scene on disk: exact 7-Scenes layout, readable by the 7-Scenes loader,
bit-identical per seed, written atomically, bad options rejected by name."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoloc.data import open_scene
from geoloc.data.synth import (
    DEPTH_INVALID,
    SynthConfig,
    camera_path,
    format_pose,
    read_lookalike_frames,
    read_sequence_plans,
    synthesize_scene,
)
from geoloc.data.synth import writer as synth_writer
from geoloc.data.synth.paths import FILE_FROM_SCENE
from geoloc.geometry import compose, pose_to_matrix

TINY = dict(
    size=(32, 24), train_seqs=2, test_seqs=1, val_seqs=1, train_walks=1, frames=5, texel_m=0.05
)
_NUMBER = r"-?\d\.\d{7}e[+-]\d{3}"
_POSE_LINE = re.compile(rf"^(?:{_NUMBER}\t){{4}}$")


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    return synthesize_scene(tmp_path_factory.mktemp("synth"), name="tiny", **TINY)


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _png_header(path: Path) -> tuple[int, int]:
    """(bit depth, colour type) from the PNG IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return data[24], data[25]


def test_layout_and_split_files(scene_dir: Path) -> None:
    names = sorted(p.name for p in scene_dir.iterdir())
    assert names == [
        "TestSplit.txt",
        "TrainSplit.txt",
        "ValSplit.txt",
        "scene.json",
        "seq-01",
        "seq-02",
        "seq-03",
        "seq-04",
    ]
    assert (scene_dir / "TrainSplit.txt").read_bytes() == b"sequence1\nsequence2\n"
    assert (scene_dir / "TestSplit.txt").read_bytes() == b"sequence3\n"
    assert (scene_dir / "ValSplit.txt").read_bytes() == b"sequence4\n"
    expected = sorted(
        f"frame-{i:06d}.{kind}" for i in range(5) for kind in ("color.png", "depth.png", "pose.txt")
    )
    for seq in ("seq-01", "seq-02", "seq-03", "seq-04"):
        assert sorted(p.name for p in (scene_dir / seq).iterdir()) == expected
    # nothing but the scene is left in the parent folder (no temporary folders)
    assert [p.name for p in scene_dir.parent.iterdir()] == ["tiny"]


def test_no_val_split_file_without_val_sequences(tmp_path: Path) -> None:
    root = synthesize_scene(tmp_path, **{**TINY, "val_seqs": 0, "train_seqs": 1, "frames": 1})
    assert not (root / "ValSplit.txt").exists()
    assert (root / "TestSplit.txt").read_text() == "sequence2\n"


def test_pose_text_layout_and_values(scene_dir: Path) -> None:
    config = SynthConfig(name="tiny", **TINY)
    for number in (1, 3):
        expected = pose_to_matrix(compose(FILE_FROM_SCENE, camera_path(config, number))).numpy()
        for i in range(5):
            text = (scene_dir / f"seq-{number:02d}" / f"frame-{i:06d}.pose.txt").read_text()
            lines = text.split("\n")
            assert lines[-1] == "" and len(lines) == 5
            assert all(_POSE_LINE.match(line) for line in lines[:4]), text
            values = np.array([[float(v) for v in line.split("\t")[:4]] for line in lines[:4]])
            np.testing.assert_allclose(values, expected[i], rtol=1e-7, atol=1e-8)
            assert lines[3] == "0.0000000e+000\t0.0000000e+000\t0.0000000e+000\t1.0000000e+000\t"


def test_format_pose_matches_7scenes_notation() -> None:
    T = np.eye(4)
    T[0, :] = [0.99935108, -0.015576084, -0.0, -123.4]
    text = format_pose(T)
    assert (
        text.splitlines()[0] == "9.9935108e-001\t-1.5576084e-002\t0.0000000e+000\t-1.2340000e+002\t"
    )
    assert (
        text.splitlines()[1] == "0.0000000e+000\t1.0000000e+000\t0.0000000e+000\t0.0000000e+000\t"
    )
    with pytest.raises(ValueError, match="4x4"):
        format_pose(np.eye(3))


def test_png_formats(scene_dir: Path) -> None:
    frame = scene_dir / "seq-02" / "frame-000003"
    assert _png_header(Path(f"{frame}.color.png")) == (8, 2)  # 8-bit RGB
    assert _png_header(Path(f"{frame}.depth.png")) == (16, 0)  # 16-bit grey
    colour = cv2.imread(f"{frame}.color.png", cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(f"{frame}.depth.png", cv2.IMREAD_UNCHANGED)
    assert colour.shape == (24, 32, 3) and colour.dtype == np.uint8
    assert depth.shape == (24, 32) and depth.dtype == np.uint16
    # a closed room: every pixel has a depth, within the room's diagonal, in millimetres
    assert 200 < depth.min() and depth.max() < 10_500 and DEPTH_INVALID not in depth


def test_depth_beyond_range_is_invalid(tmp_path: Path) -> None:
    config = {**TINY, "train_seqs": 1, "train_walks": 0, "test_seqs": 0, "val_seqs": 0, "frames": 3}
    full = synthesize_scene(tmp_path, name="full", **config)
    cut = synthesize_scene(tmp_path, name="cut", depth_max_m=2.5, **config)
    for i in range(3):
        d_full = cv2.imread(str(full / f"seq-01/frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        d_cut = cv2.imread(str(cut / f"seq-01/frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        far = d_full > 2500
        assert np.all(d_cut[far] == DEPTH_INVALID)
        np.testing.assert_array_equal(d_cut[~far], d_full[~far])
    assert any(
        (cv2.imread(str(p), cv2.IMREAD_UNCHANGED) == DEPTH_INVALID).any()
        for p in (cut / "seq-01").glob("*.depth.png")
    )


def test_scene_json(scene_dir: Path) -> None:
    meta = json.loads((scene_dir / "scene.json").read_text())
    config = meta["config"]
    # what the options asked for, as plain JSON (tuples become lists) ...
    assert config["name"] == "tiny" and config["size"] == [32, 24] and config["frames"] == 5
    assert (config["train_seqs"], config["test_seqs"], config["val_seqs"]) == (2, 1, 1)
    assert config["train_walks"] == 1 and config["texel_m"] == 0.05
    # ... and every other setting, so that the scene can be rendered again from scene.json
    assert set(config) == {f.name for f in dataclasses.fields(SynthConfig)}
    assert SynthConfig(**{**config, "size": tuple(config["size"])}) == SynthConfig(
        name="tiny", **TINY
    )
    assert meta["intrinsics"] == {
        "width": 32,
        "height": 24,
        "fx": 585 * 32 / 640,
        "fy": 585 * 32 / 640,
        "cx": 16.0,
        "cy": 12.0,
    }
    assert meta["splits"] == {"train": ["seq-01", "seq-02"], "test": ["seq-03"], "val": ["seq-04"]}
    assert set(meta["lookalike"]["views"]) == {"seq-01", "seq-02", "seq-03", "seq-04"}
    assert meta["plans"] == {"seq-01": "tour", "seq-02": "walk", "seq-03": "tour", "seq-04": "tour"}


def test_plans_number_walks_last_in_each_split() -> None:
    config = SynthConfig(
        train_seqs=3, train_walks=1, test_seqs=2, test_walks=2, val_seqs=2, val_walks=0
    )
    assert [config.plan(n) for n in range(1, 8)] == [
        "tour", "tour", "walk", "walk", "walk", "tour", "tour"
    ]  # fmt: skip
    for bad in (0, 8):
        with pytest.raises(ValueError, match=f"sequence: expected 1..7, got {bad}"):
            config.plan(bad)


def test_read_sequence_plans(scene_dir: Path, tmp_path: Path) -> None:
    assert read_sequence_plans(scene_dir) == {
        "seq-01": "tour", "seq-02": "walk", "seq-03": "tour", "seq-04": "tour"
    }  # fmt: skip
    meta = json.loads((scene_dir / "scene.json").read_text())
    del meta["plans"]  # written before look-alike walks existed: every sequence is a tour
    (tmp_path / "scene.json").write_text(json.dumps(meta))
    assert set(read_sequence_plans(tmp_path).values()) == {"tour"}
    meta["plans"] = {"seq-01": "stroll"}
    (tmp_path / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"scene\.json: not a geoloc synth.*stroll"):
        read_sequence_plans(tmp_path)


def test_seven_scenes_loader_reads_it(scene_dir: Path) -> None:
    scene = open_scene("7scenes", scene_dir.parent, "tiny")
    train, test = scene.sequences("train"), scene.sequences("test")
    assert [s.name for s in train] == ["seq-01", "seq-02"] and [s.name for s in test] == ["seq-03"]
    config = SynthConfig(name="tiny", **TINY)
    for seq, number in ((train[1], 2), (test[0], 3)):
        assert len(seq.image_paths) == 5 and seq.stamps.tolist() == list(range(5))
        expected = pose_to_matrix(compose(FILE_FROM_SCENE, camera_path(config, number)))
        torch.testing.assert_close(pose_to_matrix(seq.poses), expected, atol=1e-6, rtol=0)


def test_deterministic_per_seed(tmp_path: Path, scene_dir: Path) -> None:
    again = synthesize_scene(tmp_path, name="tiny", **TINY)
    assert _digest(again) == _digest(scene_dir)
    other = synthesize_scene(tmp_path, name="other", seed=1, **TINY)
    changed = {k for k, v in _digest(other).items() if _digest(scene_dir).get(k) != v}
    assert "seq-01/frame-000000.color.png" in changed
    assert "seq-01/frame-000000.pose.txt" in changed


def test_existing_scene_needs_overwrite(tmp_path: Path) -> None:
    config = {**TINY, "train_seqs": 1, "test_seqs": 0, "val_seqs": 0, "frames": 1}
    root = synthesize_scene(tmp_path, **config)
    (root / "stale.txt").write_text("from before")
    with pytest.raises(ValueError, match="already exists"):
        synthesize_scene(tmp_path, **config)
    assert synthesize_scene(tmp_path, overwrite=True, **config) == root
    assert not (root / "stale.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synth"]


def test_failure_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:
    calls = []

    def failing(seq_dir, index, frame, T, config):
        calls.append(index)
        if len(calls) == 3:
            raise OSError("disk full (simulated)")
        return real(seq_dir, index, frame, T, config)

    real = synth_writer.write_frame
    monkeypatch.setattr(synth_writer, "write_frame", failing)
    with pytest.raises(OSError, match="simulated"):
        synthesize_scene(tmp_path, **TINY)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("size", (32,)),
        ("size", (4, 4)),
        ("frames", 0),
        ("seed", -1),
        ("name", "../escape"),
        ("name", ""),
        ("textureless_strength", 1.5),
        ("lookalike_strength", float("nan")),
        ("repetitive", "yes"),
        ("step_m", 0.0),
        ("depth_max_m", 70.0),
        ("png_compression", 10),
        ("train_seqs", -1),
        ("train_walks", 3),
        ("val_walks", -1),
    ],
)
def test_bad_options_are_named(tmp_path: Path, option: str, value: object) -> None:
    with pytest.raises(ValueError, match=option):
        synthesize_scene(tmp_path, **{**TINY, option: value})
    assert list(tmp_path.iterdir()) == []


def test_unknown_option(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="colour"):
        synthesize_scene(tmp_path, colour="red")


def test_out_dir_must_be_a_directory(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(NotADirectoryError, match="file"):
        synthesize_scene(tmp_path / "file", **TINY)


def test_read_lookalike_frames(scene_dir: Path, tmp_path: Path) -> None:
    meta = json.loads((scene_dir / "scene.json").read_text())["lookalike"]["views"]
    frames = read_lookalike_frames(scene_dir)
    assert set(frames) == set(meta)
    for seq, alcoves in meta.items():
        for name, runs in alcoves.items():
            assert frames[seq][name] == [i for a, b in runs for i in range(a, b + 1)]
    with pytest.raises(FileNotFoundError, match=r"scene\.json"):
        read_lookalike_frames(tmp_path)
    (tmp_path / "scene.json").write_text('{"lookalike": {}}')
    with pytest.raises(ValueError, match=r"scene\.json"):
        read_lookalike_frames(tmp_path)
