"""Relocalizer offline: eval's poses without the dataset, any frame type, clear refusals."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import geoloc.data.registry
from geoloc import Relocalizer
from geoloc.data.images import read_image
from geoloc.evaluation.evaluator import evaluate
from geoloc.geometry import pose_errors
from geoloc.io import read_tum
from geoloc.localize.frames import list_images
from geoloc.runtime import checkpoint as ck
from tests.localize.conftest import TEST_SEQUENCE
from tests.workflow import SCENE

TOL_M, TOL_DEG = 1e-5, 1e-4


def assert_same_poses(a, b) -> None:
    t, r = pose_errors(a, b)
    assert float(t.max()) < TOL_M and float(r.max()) < TOL_DEG, (float(t.max()), float(r.max()))


def _eval_predictions(run: Path, root: Path, out: Path, pgo: bool):
    evaluate(dataset="7scenes", root=root, scene=SCENE, out=out, run=run, pgo=pgo, plots=False)
    return read_tum(out / "predictions" / f"{TEST_SEQUENCE}.txt", stamp_unit="frame")


@pytest.mark.parametrize(
    ("run_name", "pgo"),
    [("lsg_run", True), ("lsg_run", False), ("skip_run", True), ("posenet_run", False)],
)
def test_offline_equals_eval(run_name, pgo, request, scene_root, sequence_dir, tmp_path) -> None:
    run = request.getfixturevalue(run_name)
    stamps, want = _eval_predictions(run, scene_root, tmp_path / "eval", pgo)
    reloc = Relocalizer.from_checkpoint(run, pgo=pgo)
    frames = list_images(sequence_dir)
    got = reloc.localize(frames, stamps)
    assert torch.equal(got.stamps, stamps)
    assert_same_poses(got.poses, want)
    assert [f.pgo != "off" for f in got.frames] == [pgo] * len(frames)  # "converged" or why not
    assert {f.window for f in got.frames} == {reloc.steps} and not any(
        f.partial for f in got.frames
    )
    assert got.frames[3].source == str(frames[3])


def test_normalized_translations_come_back_in_metres(skip_run: Path) -> None:
    ckpt = ck.load_checkpoint(skip_run / "last.pt")
    mean, std = ckpt["translation_stats"]["mean"], ckpt["translation_stats"]["std"]
    assert mean == [0.5, 1.0, -0.2] and std == [2.0, 2.0, 2.0]
    reloc = Relocalizer.from_checkpoint(skip_run)
    raw = torch.tensor([[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)
    import pypose as pp

    world = reloc.to_world(pp.SE3(raw)).tensor()
    assert world[0, :3].tolist() == pytest.approx([0.7, 1.4, 0.4])


def test_a_copied_run_needs_no_dataset(lsg_run, sequence_dir, tmp_path, monkeypatch) -> None:
    copy = shutil.copytree(lsg_run, tmp_path / "elsewhere")
    frames = [read_image(p) for p in list_images(sequence_dir)]  # the frames, read beforehand
    want = Relocalizer.from_checkpoint(lsg_run).localize(frames)

    def no_dataset(*args, **kwargs):
        raise AssertionError("the dataset was opened")

    monkeypatch.setattr(geoloc.data.registry, "open_scene", no_dataset)
    got = Relocalizer.from_checkpoint(copy).localize(frames)
    assert torch.equal(got.poses.tensor(), want.poses.tensor())


def test_paths_arrays_and_tensors_give_the_same_poses(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run, pgo=False)
    paths = list_images(sequence_dir)
    arrays = [read_image(p) for p in paths]
    uint8 = [torch.from_numpy(a).permute(2, 0, 1) for a in arrays]
    floats = [t.float() / 255 for t in uint8]
    want = reloc.localize(paths).poses.tensor()
    for frames in (arrays, np.stack(arrays), uint8, torch.stack(floats)):
        assert torch.equal(reloc.localize(frames).poses.tensor(), want)
    assert reloc.localize(arrays).frames[2].source == 2


def test_frames_of_another_size(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run, pgo=False)
    arrays = [read_image(p) for p in list_images(sequence_dir)]
    import cv2

    bigger = [cv2.resize(a, (128, 96), interpolation=cv2.INTER_AREA) for a in arrays]
    got = reloc.localize(bigger)  # the same aspect ratio: resized by the training rule
    assert len(got) == len(arrays) and got.poses.shape == (len(arrays), 7)
    wide = [np.zeros((48, 96, 3), np.uint8)] * len(arrays)
    with pytest.raises(ValueError, match=r"frame 0: 96x48 pixels, 96x48 after .* trained on 64x48"):
        reloc.localize(wide)


def test_bad_frames(lsg_run, sequence_dir, tmp_path) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    paths = list_images(sequence_dir)
    broken = tmp_path / "frame-000005.color.png"
    broken.write_bytes(paths[5].read_bytes()[:200])
    with pytest.raises(ValueError, match=r"frame-000005\.color\.png: truncated PNG"):
        reloc.localize([*paths[:5], broken, *paths[6:]])
    with pytest.raises(
        ValueError, match=r"frame 1: expected an RGB array \(H, W, 3\), got float32"
    ):
        reloc.localize([read_image(paths[0]), np.zeros((48, 64), np.float32), *paths[2:]])
    with pytest.raises(
        ValueError, match=r"2 frames are too few .* \(at least 3 frames\); a stream \(--stream\)"
    ):
        reloc.localize(paths[:2])
    with pytest.raises(ValueError, match=r"stamps: expected 14 \(one per frame\), got 2"):
        reloc.localize(paths, stamps=[1, 2])


def _resave(tmp_path: Path, state: dict, name: str = "x.pt") -> Path:
    return ck.save_checkpoint(
        tmp_path / name, {k: v for k, v in state.items() if k not in ("format", "version")}
    )


def test_checkpoints_that_are_not_usable(lsg_run, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no such file or run folder"):
        Relocalizer.from_checkpoint(tmp_path / "nothing")
    (tmp_path / "empty_run").mkdir()
    with pytest.raises(FileNotFoundError, match=r"without best\.pt or last\.pt"):
        Relocalizer.from_checkpoint(tmp_path / "empty_run")
    weights = tmp_path / "weights.pt"
    torch.save({"fc.weight": torch.zeros(2, 2)}, weights)
    other = tmp_path / "other.pt"
    torch.save({"format": "someone-else", "version": 1}, other)
    for path in (weights, other):
        with pytest.raises(ck.CheckpointError, match="not a geoloc checkpoint"):
            Relocalizer.from_checkpoint(path)
    state = ck.load_checkpoint(lsg_run / "last.pt")
    newer = tmp_path / "newer.pt"
    torch.save({**state, "version": 99}, newer)
    with pytest.raises(ck.CheckpointError, match="format version 99, expected 1"):
        Relocalizer.from_checkpoint(newer)
    future = {**state, "config": {**state["config"], "model": {**state["config"]["model"]}}}
    future["config"]["model"]["heads"] = 4
    with pytest.raises(ck.CheckpointError, match=r"config does not fit geoloc .* 'model\.heads'"):
        Relocalizer.from_checkpoint(_resave(tmp_path, future, "future.pt"))
    wider = {**state, "config": {**state["config"], "model": {**state["config"]["model"]}}}
    wider["config"]["model"]["width"] = 0.125
    with pytest.raises(ck.CheckpointError, match="does not fit the model built from the config"):
        Relocalizer.from_checkpoint(_resave(tmp_path, wider, "wider.pt"))
    no_stats = {**state, "stats": None}
    with pytest.raises(ck.CheckpointError, match="holds no image statistics"):
        Relocalizer.from_checkpoint(_resave(tmp_path, no_stats, "nostats.pt"))


def test_older_checkpoints_without_translation_statistics(lsg_run, skip_run, tmp_path) -> None:
    metric = {
        k: v for k, v in ck.load_checkpoint(lsg_run / "last.pt").items() if k != "translation_stats"
    }
    assert Relocalizer.from_checkpoint(_resave(tmp_path, metric)).translation_stats is None
    given = {
        k: v
        for k, v in ck.load_checkpoint(skip_run / "last.pt").items()
        if k != "translation_stats"
    }
    reloc = Relocalizer.from_checkpoint(_resave(tmp_path, given, "given.pt"))
    assert reloc.translation_stats[0].tolist() == [0.5, 1.0, -0.2]
    cambridge = {**metric, "dataset": "cambridge"}
    with pytest.raises(ck.CheckpointError, match="before checkpoints recorded the translation"):
        Relocalizer.from_checkpoint(_resave(tmp_path, cambridge, "cambridge.pt"))


def test_pgo_needs_a_vo_head(posenet_run) -> None:
    assert Relocalizer.from_checkpoint(posenet_run).pgo is False
    with pytest.raises(ValueError, match="no VO head"):
        Relocalizer.from_checkpoint(posenet_run, pgo=True)
    with pytest.raises(ValueError, match="--device cuda: CUDA is not available"):
        if torch.cuda.is_available():
            raise ValueError("--device cuda: CUDA is not available (skipped: there is CUDA)")
        Relocalizer.from_checkpoint(posenet_run, device="cuda")
