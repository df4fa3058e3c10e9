"""``Relocalizer.from_checkpoint(run, map=MAP)`` and ``geoloc localize --map``: every pose is the
mapping package's refinement of the network's pose (offline and in a stream), optionally fused
with the network's VO; the stream stays causal; frames.jsonl says what happened per frame; a
map of another scene or camera, a missing or corrupt one, is refused naming it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pypose as pp
import pytest
import torch

from geoloc import Relocalizer
from geoloc.cli import main
from geoloc.data import open_scene
from geoloc.data.images import read_image
from geoloc.geometry import pose_errors
from geoloc.io import read_tum
from geoloc.localize import FramePose
from geoloc.mapping import (
    REASONS,
    FrameRefinement,
    MapError,
    RefineOptions,
    Refiner,
    RetrievalOptions,
    SceneMap,
    refine_and_fuse,
)
from geoloc.reporting import plot_top_view, plot_trajectory
from tests.mapping.conftest import SCENE

FRAMES = 12
MAP_KEYS = ("prior", "refined", "inliers", "reason", "matches", "inlier_ratio", "reprojection_px")

# an untrained model's poses are far off: look at every map frame and accept any PnP pose, so
# that frames do get refined (the default options leave the plumbing to the other tests)
WIDE = RefineOptions(
    retrieval=RetrievalOptions(frames=60, radius_m=100.0, angle_deg=1000.0, max_angle_deg=180.0),
    gate_m=100.0,
    gate_deg=180.0,
)


@pytest.fixture(scope="module")
def sequence(map_root: Path):
    return open_scene("7scenes", map_root, SCENE).raw_sequences("test")[0]


@pytest.fixture(scope="module")
def paths(sequence) -> list[Path]:
    return list(sequence.image_paths[:FRAMES])


def _same_refinement(got: FramePose, prior, refiner: Refiner, image: np.ndarray) -> None:
    want = refiner.refine(image, prior)
    assert got.refined is want.refined and got.reason == want.reason
    assert got.inliers == want.inliers
    assert torch.equal(got.prior.tensor(), prior.tensor())
    assert torch.equal(got.pose.tensor(), want.pose.tensor())


def test_offline_poses_are_the_refinement_of_the_networks(
    lsg_run: Path, saved_map: Path, paths: list[Path]
) -> None:
    plain = Relocalizer.from_checkpoint(lsg_run).localize(paths)
    mapped = Relocalizer.from_checkpoint(lsg_run, map=saved_map).localize(paths)
    refiner = Refiner(SceneMap.load(saved_map))
    assert len(mapped) == len(plain) == FRAMES
    for got, before, path in zip(mapped.frames, plain.frames, paths, strict=True):
        _same_refinement(got, before.pose, refiner, read_image(path))
        assert got.raw_pose is not None and torch.equal(
            got.raw_pose.tensor(), before.raw_pose.tensor()
        )
    assert all(f.reason in (None, *REASONS) for f in mapped.frames)
    assert all(f.refined is None and "refined" not in f.to_json() for f in plain.frames)
    assert mapped.mode == "offline, refined against a map"


def test_offline_wide_gate_brings_poses_closer(
    lsg_run: Path, depth_map: SceneMap, sequence, paths: list[Path]
) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run, map=depth_map, refine_options=WIDE)
    trajectory = reloc.localize(paths)
    refined = torch.tensor([bool(f.refined) for f in trajectory.frames])
    assert int(refined.sum()) >= FRAMES // 2
    dt, _ = pose_errors(trajectory.poses, sequence.poses[:FRAMES].double())
    before, _ = pose_errors(
        pp.SE3(torch.stack([f.prior.tensor() for f in trajectory.frames])),
        sequence.poses[:FRAMES].double(),
    )
    # the untrained network is metres off; matched against every map frame, PnP is not
    assert float(dt[refined].median()) < 0.3 and float(before.min()) > 1.0


def test_offline_fusion_is_the_librarys(
    lsg_run: Path, depth_map: SceneMap, paths: list[Path]
) -> None:
    fused = Relocalizer.from_checkpoint(
        lsg_run, map=depth_map, refine_options=WIDE, map_fusion=True
    ).localize(paths)
    mapped = Relocalizer.from_checkpoint(lsg_run, map=depth_map, refine_options=WIDE)
    refined = mapped.localize(paths)
    net = Relocalizer.from_checkpoint(lsg_run, pgo=False).network_sequence(paths)
    priors = torch.stack([f.prior.tensor() for f in refined.frames])

    def again(i: int, prior: pp.LieTensor) -> FrameRefinement:
        return mapped.refine_frame(mapped.prepare(paths[i], i), prior, (None, None), i)

    want = refine_and_fuse(
        again,
        [f.refinement for f in refined.frames if f.refinement is not None],
        pp.SE3(priors),
        net.chains,
    )
    # the same graph; the network's VO from one pass over clips and bridges against two
    torch.testing.assert_close(fused.poses.tensor(), want.poses.tensor(), atol=1e-4, rtol=0)
    assert fused.mode == "offline, refined against a map and fused"
    assert [f.refined for f in fused.frames] == [r.refined for r in want.refinements]


@pytest.mark.parametrize("map_fusion", [False, True])
def test_stream_refines_each_frame_as_it_comes_and_stays_causal(
    lsg_run: Path, depth_map: SceneMap, paths: list[Path], map_fusion: bool
) -> None:
    images = [read_image(p) for p in paths]
    reloc = Relocalizer.from_checkpoint(
        lsg_run, map=depth_map, refine_options=WIDE, map_fusion=map_fusion
    )
    session = reloc.stream()
    assert session.map_fusion is map_fusion
    full = [session.push(image, i) for i, image in enumerate(images)]
    plain = Relocalizer.from_checkpoint(lsg_run).stream()
    before = [plain.push(image, i) for i, image in enumerate(images)]
    refiner = Refiner(depth_map, WIDE)
    for got, b, image in zip(full, before, images, strict=True):
        assert torch.equal(got.prior.tensor(), b.pose.tensor())
        if not map_fusion:
            _same_refinement(got, b.pose, refiner, image)
    assert sum(bool(f.refined) for f in full) >= FRAMES // 2
    if map_fusion:  # the fused poses differ from the refined ones where neighbours pull
        assert any(
            not torch.equal(f.pose.tensor(), f.refinement.pose.tensor())
            for f in full
            if f.refinement is not None
        )
    # causality: a stream cut at k gives frame k (and every earlier one) the same result
    for k in (0, 3, FRAMES - 2):
        cut = reloc.stream()
        results = [cut.push(image, i) for i, image in enumerate(images[: k + 1])]
        for got, want in zip(results, full[: k + 1], strict=True):
            assert torch.equal(got.pose.tensor(), want.pose.tensor())
            assert (got.refined, got.inliers, got.reason) == (
                want.refined,
                want.inliers,
                want.reason,
            )


def test_stream_frame_that_fails_says_so_with_map_keys(
    lsg_run: Path, saved_map: Path, paths: list[Path]
) -> None:
    session = Relocalizer.from_checkpoint(lsg_run, map=saved_map).stream()
    failed = session.push(np.zeros((0, 0, 3), np.uint8))
    ok = session.push(read_image(paths[0]))
    assert failed.pose is None and failed.refined is False
    line = failed.to_json()
    assert {k: line[k] for k in ("refined", "inliers", "reason")} == {
        "refined": False,
        "inliers": None,
        "reason": None,
    }
    assert ok.refined is not None and isinstance(ok.inliers, int)


def _read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize("stream", [False, True])
def test_cli_localize_map_is_the_library_call(
    lsg_run: Path, saved_map: Path, sequence, tmp_path: Path, stream: bool, capsys
) -> None:
    images = tmp_path / "images"
    images.mkdir()
    for p in sequence.image_paths[:FRAMES]:
        shutil.copy(p, images / p.name)
    paths = sorted(images.iterdir())
    out = tmp_path / "out"
    argv = ["localize", "--checkpoint", str(lsg_run), "--images", str(images), "--out", str(out)]
    assert main([*argv, "--map", str(saved_map), *(["--stream"] if stream else [])]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    reloc = Relocalizer.from_checkpoint(lsg_run, map=saved_map, pgo=False if stream else None)
    if stream:
        session = reloc.stream()
        want = [session.push(p) for p in paths]
    else:
        want = reloc.localize(paths).frames
    _, poses = read_tum(out / "trajectory.txt", stamp_unit="frame")
    expected = torch.stack([f.pose.tensor() for f in want])
    torch.testing.assert_close(poses.tensor(), expected, atol=1e-6, rtol=0)
    lines = _read_jsonl(out / "frames.jsonl")
    assert all(set(MAP_KEYS) <= set(line) for line in lines)
    assert [x["refined"] for x in lines] == [f.refined for f in want]
    assert [x["inliers"] for x in lines] == [f.inliers for f in want]
    assert [x["reason"] for x in lines] == [f.reason for f in want]
    assert all(isinstance(x["inliers"], int) and x["reason"] in (None, *REASONS) for x in lines)
    assert (out / "trajectory.png").is_file()
    assert summary["map"] == str(saved_map)
    assert summary["refined"] == sum(bool(f.refined) for f in want)
    # without --map: no map keys, as before
    assert main([*argv[:-1], str(tmp_path / "plain")]) == 0
    plain = _read_jsonl(tmp_path / "plain" / "frames.jsonl")
    assert not any(set(MAP_KEYS) & set(line) for line in plain)
    assert "map" not in json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _altered(saved_map: Path, tmp_path: Path, change) -> Path:
    other = tmp_path / "other"
    shutil.copytree(saved_map, other)
    manifest = json.loads((other / "manifest.json").read_text())
    change(manifest)
    (other / "manifest.json").write_text(json.dumps(manifest))
    return other


def test_map_of_another_scene_is_refused(lsg_run: Path, saved_map: Path, tmp_path: Path) -> None:
    other = _altered(saved_map, tmp_path, lambda m: m["scene"].update(scene="chess"))
    with pytest.raises(MapError, match=r"other/manifest.json: a map of 7scenes scene 'chess', but"):
        Relocalizer.from_checkpoint(lsg_run, map=other)
    with pytest.raises(MapError, match=r"scene 'chess'.*trained on 7scenes scene 'room'"):
        Relocalizer.from_checkpoint(lsg_run, map=SceneMap.load(other))


def test_map_of_another_camera_is_refused(lsg_run: Path, saved_map: Path, tmp_path: Path) -> None:
    def wider(m: dict) -> None:
        m["image_size"] = {"width": 160, "height": 90}

    other = _altered(saved_map, tmp_path, wider)
    with pytest.raises(MapError, match=r"other/manifest.json: a map of 160x90 images, but the "):
        Relocalizer.from_checkpoint(lsg_run, map=other)


def test_missing_or_corrupt_map_is_refused(
    lsg_run: Path, saved_map: Path, paths: list[Path], tmp_path: Path, capsys
) -> None:
    with pytest.raises(MapError, match=r"not a scene map: no manifest\.json"):
        Relocalizer.from_checkpoint(lsg_run, map=tmp_path / "nowhere")
    broken = tmp_path / "broken"
    shutil.copytree(saved_map, broken)
    data = (broken / "points.npy").read_bytes()
    (broken / "points.npy").write_bytes(data[: len(data) // 2])
    with pytest.raises(MapError, match=r"points\.npy"):
        Relocalizer.from_checkpoint(lsg_run, map=broken)
    with pytest.raises(ValueError, match=r"map_fusion=True .* needs a map"):
        Relocalizer.from_checkpoint(lsg_run, map_fusion=True)
    out = tmp_path / "out"
    images = str(paths[0].parent)
    argv = ["localize", "--checkpoint", str(lsg_run), "--images", images, "--out", str(out)]
    assert main([*argv, "--map", str(broken)]) == 1
    assert "points.npy" in capsys.readouterr().err
    assert not out.exists()


def test_plots_mark_refined_frames(tmp_path: Path) -> None:
    positions = np.random.default_rng(0).normal(size=(10, 3))
    refined = np.arange(10) % 3 != 0
    assert plot_top_view(tmp_path / "a.png", positions, refined=refined).is_file()
    errors = np.abs(positions[:, 0])
    assert plot_trajectory(
        tmp_path / "e.png", positions, positions + 0.1, errors, refined=refined
    ).is_file()
    with pytest.raises(ValueError, match="refined: expected"):
        plot_top_view(tmp_path / "b.png", positions, refined=refined[:4])
