"""data.novel_views: training clips re-rendered from depth at a displaced pose, and refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pypose as pp
import pytest
import torch

from geoloc.data import ClipDataset, compute_statistics, open_scene
from geoloc.data.depth import SEVEN_SCENES_INTRINSICS, scene_depth
from geoloc.data.errors import DatasetError
from geoloc.data.memframes import preload_frames
from geoloc.data.novelviews import novel_views_for
from geoloc.data.synth import (
    Renderer,
    SynthConfig,
    build_scene,
    intrinsics_matrix,
    synthesize_scene,
)
from geoloc.data.synth.paths import FILE_FROM_SCENE
from geoloc.data.transforms import resize_short_side
from geoloc.geometry import compose, invert, pose_errors, pose_to_matrix, relative_pose
from tests.data.fixtures import write_7scenes, write_cambridge

SIZE = (96, 72)
SHORT = 48
OPTIONS = {"max_translation_m": 0.1, "max_rotation_deg": 5.0, "min_valid_fraction": 0.6}


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("nv")
    synthesize_scene(
        root, SynthConfig(name="room", size=SIZE, train_seqs=1, test_seqs=1, val_seqs=0, frames=12)
    )
    return root


def _hook(scene, sequences, probability=1.0, **extra):
    stats = compute_statistics(sequences, size=SHORT, cache_dir=scene.cache_dir)
    return novel_views_for(
        scene,
        sequences,
        probability=probability,
        **{**OPTIONS, **extra},
        shorter_side=SHORT,
        statistics=stats,
        normalization="mean_image",
    ), stats


def _clip(sequences, hook, k=0):
    return ClipDataset(sequences, steps=4, skip=2, mode="train", as_uint8=True, clip_hook=hook)[k]


def test_a_novel_view_clip_is_what_the_renderer_draws_at_its_label(synth_root):
    scene = open_scene("7scenes", synth_root, "room")
    train = scene.sequences("train")
    hook, stats = _hook(scene, train)
    dataset = ClipDataset(train, steps=4, skip=2, mode="train", as_uint8=True)
    renderer = Renderer(
        build_scene(SynthConfig(name="room", size=SIZE)), SIZE, intrinsics_matrix(SIZE)
    )
    torch.manual_seed(0)
    for k in (0, 3):
        plain = dataset[k]
        q, indices = dataset.clip_indices(k)
        warped = hook.warp_clip(plain["images"], train[q], indices, plain["poses"])
        assert warped is not None
        images, labels, valid = warped
        poses = pp.SE3(labels.to(torch.float64))
        assert images.dtype == torch.uint8 and images.shape[-2:] == (SHORT, 64)

        # One offset for the whole clip: P_i^-1 P_i' is the same for every frame, and small.
        offsets = relative_pose(pp.SE3(plain["poses"].to(torch.float64)), poses)
        t, r = pose_errors(offsets, pp.SE3(offsets.tensor()[:1].expand(len(offsets), 7)))
        assert float(t.max()) < 1e-5 and float(r.max()) < 1e-2
        t0, r0 = pose_errors(offsets[:1], pp.identity_SE3(1, dtype=torch.float64))
        assert 0 < float(t0) <= 0.1 + 1e-6 and float(r0) <= 5.0 + 1e-3

        # The label is the truth: the renderer's view at the label pose, brought to the
        # training size as the frames are, matches the warped frames where they are valid.
        assert float(valid.flatten(1).float().mean(1).min()) >= OPTIONS["min_valid_fraction"]
        fill = (stats.mean_image * 255).round()
        for frame, pose, ok in zip(images, poses, valid, strict=True):
            T = pose_to_matrix(compose(invert(FILE_FROM_SCENE), pose)).numpy()
            bgr = renderer.render(T[:3, :3], T[:3, 3]).bgr[..., ::-1].copy()
            truth = resize_short_side(torch.from_numpy(bgr).permute(2, 0, 1)[None] / 255.0, SHORT)
            diff = (frame.float() - truth[0] * 255.0).abs()
            assert float(diff[:, ok].mean()) < 6.0
            assert torch.equal(frame[:, ~ok].float(), fill[:, ~ok])  # holes: the mean image


def test_probability_zero_and_unwarped_frames_are_untouched(synth_root):
    scene = open_scene("7scenes", synth_root, "room")
    train = scene.sequences("train")
    hook, _ = _hook(scene, train, probability=0.0)
    a, b = _clip(train, hook), _clip(train, None)
    assert torch.equal(a["images"], b["images"]) and torch.equal(a["poses"], b["poses"])


def test_holes_are_filled_with_the_mean_image(synth_root):
    scene = open_scene("7scenes", synth_root, "room")
    train = scene.sequences("train")
    hook, stats = _hook(
        scene, train, max_translation_m=0.4, max_rotation_deg=15.0, min_valid_fraction=0.0
    )
    torch.manual_seed(1)
    images = _clip(train, hook)["images"].to(torch.float32) / 255.0
    base = resize_short_side(_clip(train, None)["images"].to(torch.float32) / 255.0, SHORT)
    changed = (images - base).abs().amax(1) > 0.02
    near_mean = (images - stats.mean_image[None]).abs().amax(1) <= 1 / 255 + 1e-6
    assert bool(changed.any()) and bool(near_mean.any())


def test_normalized_translations_get_the_offset_in_pose_units(synth_root):
    mean, std = [1.0, 2.0, 3.0], [2.0, 2.0, 2.0]
    scene = open_scene(
        "7scenes", synth_root, "room", translation_stats=(torch.tensor(mean), torch.tensor(std))
    )
    train = scene.sequences("train")
    hook, _ = _hook(scene, train)
    torch.manual_seed(2)
    item, plain = _clip(train, hook), _clip(train, None)

    def metric(p):
        t = p[:, :3].double() * 2.0 + torch.tensor(mean)
        return pp.SE3(torch.cat([t, p[:, 3:].double()], 1))

    offsets = relative_pose(metric(plain["poses"]), metric(item["poses"]))
    t, r = pose_errors(offsets, pp.SE3(offsets.tensor()[:1].expand(len(offsets), 7)))
    assert float(t.max()) < 1e-5 and float(r.max()) < 1e-2  # rigid in metres too

    scene = open_scene(
        "7scenes", synth_root, "room", normalize_translation=True, translation_scale="per_axis"
    )
    with pytest.raises(ValueError, match="each translation axis"):
        _hook(scene, scene.sequences("train"))


def test_a_dataset_without_depth_is_refused_by_name(tmp_path):
    write_cambridge(tmp_path, "court", {"seq1": 4}, {"seq2": 4})
    scene = open_scene("cambridge", tmp_path, "court")
    with pytest.raises(ValueError, match="the cambridge dataset has no depth maps"):
        scene_depth(scene, scene.sequences("train"))


def test_a_frame_without_depth_is_named(tmp_path):
    write_7scenes(tmp_path, "chess", {"seq-01": 4, "seq-02": 4}, train=[1], test=[2])
    missing = tmp_path / "chess" / "seq-01" / "frame-000002.depth.png"
    missing.unlink()
    scene = open_scene("7scenes", tmp_path, "chess")
    with pytest.raises(DatasetError, match=r"frame-000002\.depth\.png: no depth map"):
        scene_depth(scene, scene.sequences("train"))


def test_intrinsics_come_from_scene_json_or_7scenes(tmp_path, synth_root):
    write_7scenes(tmp_path, "chess", {"seq-01": 3, "seq-02": 3}, train=[1], test=[2])
    scene = open_scene("7scenes", tmp_path, "chess")
    depth = scene_depth(scene, scene.sequences("train"))
    assert (depth.fx, depth.fy, depth.cx, depth.cy, *depth.size) == SEVEN_SCENES_INTRINSICS
    K = depth.intrinsics_at(320, 240)  # half size: focal halves, pixel centres stay centres
    assert torch.allclose(K[0], torch.tensor([292.5, 0.0, 159.75], dtype=torch.float64))

    synth = open_scene("7scenes", synth_root, "room")
    meta = json.loads((synth_root / "room" / "scene.json").read_text())["intrinsics"]
    d = scene_depth(synth, synth.sequences("train"))
    assert (d.fx, d.cx, d.size) == (meta["fx"], meta["cx"], SIZE)

    (tmp_path / "chess" / "scene.json").write_text(json.dumps({"intrinsics": {"fx": 500}}))
    with pytest.raises(DatasetError, match=r"scene\.json: views rendered from depth need"):
        scene_depth(scene, scene.sequences("train"))


def test_a_depth_map_of_another_size_is_named(tmp_path):
    write_7scenes(tmp_path, "chess", {"seq-01": 3, "seq-02": 3}, train=[1], test=[2])
    scene = open_scene("7scenes", tmp_path, "chess")
    depth = scene_depth(scene, scene.sequences("train"))  # 640x480 intrinsics, 32x24 maps
    with pytest.raises(DatasetError, match="depth map is 32x24 but the intrinsics"):
        depth.read(scene.sequences("train")[0].image_paths[0])


def test_frames_held_in_memory_get_the_same_view_unrounded(synth_root):
    # memframes hands the hook float32 frames at the training size; the view is the uint8
    # path's before its rounding to 8 bits
    scene = open_scene("7scenes", synth_root, "room")
    train = scene.sequences("train")
    hook, _ = _hook(scene, train)
    held = preload_frames(train, SHORT, limit_bytes=1 << 30)
    assert held is not None
    torch.manual_seed(3)
    from_disk = _clip(train, hook)
    torch.manual_seed(3)
    from_memory = ClipDataset(train, steps=4, skip=2, mode="train", frames=held, clip_hook=hook)[0]
    image = from_memory["images"]
    assert image.dtype == torch.float32 and image.shape == from_disk["images"].shape
    assert torch.equal((image * 255.0).round().to(torch.uint8), from_disk["images"])
    unwarped = held.read(from_memory["sequence"], from_memory["indices"].tolist())
    assert (image - unwarped).abs().mean() > 0.01
    assert torch.equal(from_memory["poses"], from_disk["poses"])
