"""Building a map: points from depth (checked against the scene's own geometry), points from
an imported COLMAP model's observations, and the scenes that cannot have a map."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from geoloc.data import open_scene
from geoloc.data.images import read_image
from geoloc.data.importing import ImportOptions, import_colmap
from geoloc.data.importing.sfm import read_scene_sfm
from geoloc.geometry import compose, logq_to_pose, pose_errors, project_points
from geoloc.mapping import FeatureOptions, Refiner, SceneMap
from geoloc.mapping.features import extract, resize_to_working
from tests.data.fixtures import write_tum
from tests.io.captures import Camera, Image, export_synth, world_to_camera, write_colmap_text
from tests.mapping.conftest import SCENE


def test_depth_points_reproject_onto_their_keypoints(depth_map: SceneMap) -> None:
    assert depth_map.source["kind"] == "depth" and depth_map.image_size == (160, 120)
    K = torch.from_numpy(depth_map.intrinsics)
    for i in (0, len(depth_map) // 2):
        rows = depth_map.frame(i)
        uv, z = project_points(
            K, depth_map.pose_tensor()[i], torch.from_numpy(depth_map.points[rows]).double()
        )
        np.testing.assert_allclose(uv.numpy(), depth_map.keypoints[rows], atol=1e-3)
        assert bool((z > 0).all())


def test_depth_edges_and_every(map_root: Path, depth_map: SceneMap) -> None:
    assert depth_map.build_info["dropped_keypoints"]["depth_edge"] > 0
    half = SceneMap.build("7scenes", map_root, SCENE, every=3, features="orb")
    assert len(half) <= -(-60 // 3) and half.features.kind == "orb"
    assert half.descriptors.shape[1] == 32


def test_a_scene_without_depth_or_points_is_refused(map_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "root"
    shutil.copytree(map_root / SCENE, root / SCENE)
    for f in (root / SCENE).rglob("*.depth.png"):
        f.unlink()
    with pytest.raises(ValueError, match=r"7scenes scene .*: cannot build a map: no depth map"):
        SceneMap.build("7scenes", root, SCENE)
    with pytest.raises(ValueError, match="it has no sfm/ folder"):
        SceneMap.build("7scenes", map_root, SCENE, source="sfm")
    with pytest.raises(ValueError, match=r"--depth-dir .*: no such folder"):
        SceneMap.build("7scenes", root, SCENE, depth_dir=tmp_path / "nowhere")


def test_a_dataset_without_depth_or_points_is_refused_by_name(tmp_path: Path) -> None:
    write_tum(tmp_path, "office", {"a": 6, "b": 5}, train=["a"], test=["b"])
    with pytest.raises(
        ValueError, match=r"tum scene .*office: cannot build a map: the tum dataset has neither"
    ):
        SceneMap.build("tum", tmp_path, "office")


def test_depth_dir_reads_depth_from_another_folder(map_root: Path, tmp_path: Path) -> None:
    root, depth = tmp_path / "root", tmp_path / "depth"
    shutil.copytree(map_root / SCENE, root / SCENE)
    for f in (root / SCENE).rglob("*.depth.png"):
        target = depth / f.relative_to(root / SCENE)
        target.parent.mkdir(parents=True, exist_ok=True)
        f.rename(target)
    a = SceneMap.build("7scenes", root, SCENE, every=10, depth_dir=depth)
    b = SceneMap.build("7scenes", map_root, SCENE, every=10)
    np.testing.assert_array_equal(a.points, b.points)


def _colmap_from_depth(map_root: Path, out: Path) -> Path:
    """The scene as a COLMAP model whose points are SIFT keypoints lifted with depth: one 3D
    point per observation, observations in COLMAP's pixel convention (+0.5)."""
    export = export_synth(map_root, SCENE, out)
    depth_map = SceneMap.build("7scenes", map_root, SCENE, every=1, split="train")
    test_map = SceneMap.build("7scenes", map_root, SCENE, every=1, split="test")
    by_name = {}
    for m, seq_no in ((depth_map, 1), (test_map, 2)):
        for i, frame in enumerate(m.frames):
            k = int(frame.split("frame-")[1][:6])
            by_name[f"seq{seq_no}/{k:06d}.png"] = (m, i)
    images, points, pid = [], [], 1
    for idx, (name, row) in enumerate(zip(export.names, export.poses, strict=True)):
        q, t = world_to_camera(row)
        obs = []
        if name in by_name:
            m, i = by_name[name]
            for (x, y), p in zip(m.keypoints[m.frame(i)], m.points[m.frame(i)], strict=True):
                obs.append((float(x) + 0.5, float(y) + 0.5, pid))
                points.append(f"{pid} {float(p[0])!r} {float(p[1])!r} {float(p[2])!r} 0 0 0 0.5")
                pid += 1
        obs.append((3.0, 4.0, -1))  # an untriangulated keypoint: not kept
        images.append(Image(idx + 1, q, t, 1, name, obs))
    w, h = export.size
    camera = Camera(1, "PINHOLE", w, h, [585 * w / 640, 585 * w / 640, w / 2 + 0.5, h / 2 + 0.5])
    model = write_colmap_text(out / "sparse", [camera], images, points=False)
    (model / "points3D.txt").write_text("\n".join(points) + "\n")
    return export.images


def test_colmap_points_path(map_root: Path, tmp_path: Path) -> None:
    images = _colmap_from_depth(map_root, tmp_path / "capture")
    result = import_colmap(
        tmp_path / "capture" / "sparse",
        images,
        tmp_path / "imported",
        "room",
        ImportOptions(test_seqs=("seq2",)),
    )
    sfm = read_scene_sfm(result.scene_dir)
    assert sfm is not None and len(sfm.points) > 0
    sfm_map = SceneMap.build("7scenes", tmp_path / "imported", "room", every=1)
    assert sfm_map.source["kind"] == "sfm"
    assert len(sfm_map.points) > 0.9 * len(SceneMap.build("7scenes", map_root, SCENE).points)
    # a test frame refines from a prior 0.1 m off as it does against the depth map, whose
    # points the model's are
    seq = open_scene("7scenes", tmp_path / "imported", "room").raw_sequences("test")[0]
    gt = seq.poses.double()[53]
    prior = compose(gt, logq_to_pose(torch.tensor([0.1, 0, 0, 0, 0, 0], dtype=torch.float64)))
    image = read_image(seq.image_paths[53])
    fr = Refiner(sfm_map).refine(image, prior)
    by_depth = Refiner(SceneMap.build("7scenes", map_root, SCENE, every=1)).refine(image, prior)
    t, r = pose_errors(fr.pose, gt)
    assert fr.refined and float(t) < 0.03 and float(r) < 1.0
    assert fr.inliers == by_depth.inliers
    t, r = pose_errors(fr.pose, by_depth.pose)
    assert float(t) < 1e-3 and float(r) < 0.02


def test_features_are_recorded_and_uint8(map_root: Path) -> None:
    image = read_image(next((map_root / SCENE / "seq-01").glob("*.color.png")))
    f = extract(resize_to_working(image, 120), FeatureOptions())
    assert f.descriptors.dtype == np.uint8 and f.descriptors.shape[1] == 128
    assert f.keypoints.dtype == np.float32
    with pytest.raises(ValueError, match="features: expected one of sift, orb"):
        FeatureOptions(kind="surf")  # type: ignore[arg-type]


def test_eval_and_localize_against_the_map_of_an_imported_colmap_scene(
    map_root: Path, tmp_path: Path
) -> None:
    from geoloc.cli import main
    from geoloc.training.loop import train
    from tests.workflow import eval_argv, write_config

    images = _colmap_from_depth(map_root, tmp_path / "capture")
    root = tmp_path / "imported"
    import_colmap(
        tmp_path / "capture" / "sparse", images, root, "room", ImportOptions(test_seqs=("seq2",))
    )
    build = ["map", "build", "--dataset", "7scenes", "--root", str(root), "--scene", "room"]
    assert main([*build, "--every", "4", "--out", str(tmp_path / "map")]) == 0
    assert SceneMap.load(tmp_path / "map").source["kind"] == "sfm"
    cfg = write_config(tmp_path / "c.yaml", train={"max_steps": 2, "validate_every": 2})
    cfg.write_text(cfg.read_text().replace("validation: holdout", "validation: none"))
    train(cfg, dataset="7scenes", root=root, scene="room", out=tmp_path / "run", progress=False)
    argv = eval_argv(
        tmp_path / "run", root, tmp_path / "eval", "--map", str(tmp_path / "map"), scene="room"
    )
    assert main(argv) == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["refinement"]["frames"] == metrics["frames"]
    seq = open_scene("7scenes", root, "room").raw_sequences("test")[0]
    localize = ["localize", "--checkpoint", str(tmp_path / "run"), "--map", str(tmp_path / "map")]
    for mode in ([], ["--stream"]):
        out = tmp_path / ("loc" + "".join(mode))
        images_dir = str(seq.image_paths[0].parent)
        assert main([*localize, "--images", images_dir, *mode, "--out", str(out)]) == 0
        lines = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines()]
        assert len(lines) == len(seq) and all(
            {"refined", "inliers", "reason"} <= set(x) for x in lines
        )
