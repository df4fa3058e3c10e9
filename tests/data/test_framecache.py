"""The frame cache: written once, resumable, keyed (never stale), read back as the decoder would."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from geoloc.cli import main
from geoloc.data import (
    BatchTransform,
    ClipDataset,
    DatasetError,
    compute_statistics,
    make_transform,
    open_frame_cache,
    open_scene,
    prepare_frames,
)
from geoloc.data import framecache as fc
from geoloc.data.images import read_image
from tests.data.fixtures import smooth_image, write_7scenes, write_png

SIZE = 32  # 64x48 frames -> 42x32


def _scene(root: Path):
    write_7scenes(
        root, "s", {"seq-01": 9, "seq-02": 8, "seq-03": 7}, train=[1, 2], test=[3], size=(64, 48)
    )
    return open_scene("7scenes", root, "s")


def _all(scene):
    return [*scene.sequences("train"), *scene.sequences("test")]


def test_prepare_writes_every_frame_resized_and_resumes(tmp_path: Path) -> None:
    scene = _scene(tmp_path)
    report = prepare_frames(scene, size=SIZE)
    assert {n: r["state"] for n, r in report["sequences"].items()} == dict.fromkeys(
        ["seq-01", "seq-02", "seq-03"], "written"
    )
    assert report["frames"] == 24 and report["bytes"] == 24 * 32 * 42 * 3
    folder = fc.frames_folder(scene, SIZE)
    assert folder == tmp_path / "s" / ".geoloc_cache" / f"frames_{SIZE}"
    array = np.load(folder / "seq-02.npy")
    seq = scene.sequences("train")[1]
    assert array.shape == (8, 32, 42, 3) and array.dtype == np.uint8
    for i in (0, 7):
        assert np.array_equal(array[i], fc.resized_frame(seq.image_paths[i], SIZE))
    index = json.loads((folder / "seq-02.json").read_text())
    assert index["frames"] == 8 and index["shape"] == [8, 32, 42, 3]
    again = prepare_frames(scene, size=SIZE)
    assert {r["state"] for r in again["sequences"].values()} == {"reused"}
    assert fc.cache_status(scene, _all(scene), SIZE) == dict.fromkeys(
        ["seq-01", "seq-02", "seq-03"], "current"
    )


def test_an_image_changed_in_place_makes_its_sequence_stale(tmp_path: Path) -> None:
    scene = _scene(tmp_path)
    prepare_frames(scene, size=SIZE)
    image = scene.sequences("train")[0].image_paths[3]
    write_png(image, smooth_image(np.random.default_rng(99), (64, 48)))
    stamp = image.stat().st_mtime_ns + 10**9
    os.utime(image, ns=(stamp, stamp))
    status = fc.cache_status(scene, _all(scene), SIZE)
    assert status == {"seq-01": "stale", "seq-02": "current", "seq-03": "current"}
    with pytest.warns(UserWarning, match=r"'seq-01' at size 32 is stale \(the images changed"):
        assert open_frame_cache(scene, scene.sequences("train"), SIZE, "auto") is None
    with pytest.raises(DatasetError, match=r"geoloc prepare 7scenes --root .* --scene s --size 32"):
        open_frame_cache(scene, scene.sequences("train"), SIZE, "require")
    redo = prepare_frames(scene, size=SIZE)
    assert redo["sequences"]["seq-01"]["state"] == "redone"
    assert redo["sequences"]["seq-02"]["state"] == "reused"
    fresh = np.load(fc.frames_folder(scene, SIZE) / "seq-01.npy")
    assert np.array_equal(fresh[3], fc.resized_frame(image, SIZE))


def test_a_killed_prepare_leaves_whole_sequences_only(tmp_path: Path, monkeypatch) -> None:
    scene = _scene(tmp_path)
    calls = {"n": 0}
    real = fc.resized_frame

    def dies_in_the_second_sequence(path: Path, size: int) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] == 13:
            raise KeyboardInterrupt
        return real(path, size)

    monkeypatch.setattr(fc, "resized_frame", dies_in_the_second_sequence)
    with pytest.raises(KeyboardInterrupt):
        prepare_frames(scene, size=SIZE, workers=1)
    folder = fc.frames_folder(scene, SIZE)
    assert sorted(p.name for p in folder.iterdir()) == ["seq-01.json", "seq-01.npy"]
    monkeypatch.setattr(fc, "resized_frame", real)
    states = {n: r["state"] for n, r in prepare_frames(scene, size=SIZE)["sequences"].items()}
    assert states == {"seq-01": "reused", "seq-02": "written", "seq-03": "written"}


def test_modes_and_what_a_missing_cache_does(tmp_path: Path) -> None:
    scene = _scene(tmp_path)
    train = scene.sequences("train")
    assert open_frame_cache(scene, train, SIZE, "auto") is None  # never prepared: silent
    with pytest.raises(DatasetError, match=r"is missing .*not prepared"):
        open_frame_cache(scene, train, SIZE, "require")
    prepare_frames(scene, size=SIZE)
    assert open_frame_cache(scene, train, SIZE, "off") is None
    assert open_frame_cache(scene, train, 16, "auto") is None  # another size: not prepared
    store = open_frame_cache(scene, train, SIZE, "require")
    assert store is not None and "seq-01" in store and "seq-03" not in store
    first = store.read("seq-01", [0, 2])
    copy = pickle.loads(pickle.dumps(store))  # what a DataLoader worker gets: no open maps
    assert copy._arrays == {} and np.array_equal(copy.read("seq-01", [0, 2]), first)
    with pytest.raises(ValueError, match="frame_cache: expected"):
        open_frame_cache(scene, train, SIZE, "sometimes")  # type: ignore[arg-type]


def test_cached_clips_match_decoded_clips(tmp_path: Path) -> None:
    scene = _scene(tmp_path)
    prepare_frames(scene, size=SIZE)
    train = scene.sequences("train")
    store = open_frame_cache(scene, train, SIZE, "require")
    decoded_stats = compute_statistics(train, size=SIZE, cache_dir=scene.cache_dir)
    cached_stats = compute_statistics(train, size=SIZE, cache_dir=scene.cache_dir, frames=store)
    assert cached_stats.key != decoded_stats.key  # kept apart: 8-bit frames
    assert float((cached_stats.mean_image - decoded_stats.mean_image).abs().max()) < 1 / 255
    t = make_transform(size=SIZE, statistics=decoded_stats, crop="center")
    decoded = ClipDataset(train, steps=3, transform=t)
    cached = ClipDataset(train, steps=3, transform=t, frames=store)
    for k in (0, 5, len(decoded) - 1):
        a, b = decoded[k]["images"], cached[k]["images"]
        assert a.shape == b.shape == (3, 3, 32, 32)
        assert float((a - b).abs().max()) <= 0.5 / 255 + 1e-6
    raw = ClipDataset(train, steps=3, frames=store, as_uint8=True)[0]["images"]
    assert raw.dtype == torch.uint8 and raw.shape == (3, 3, 32, 42)
    with pytest.raises(ValueError, match="holds none of"):
        ClipDataset(scene.sequences("test"), steps=3, frames=store)
    with pytest.raises(ValueError, match="give no transform"):
        ClipDataset(train, steps=3, transform=t, frames=store, as_uint8=True)


def test_cached_frames_of_one_sequence_must_share_a_size(tmp_path: Path) -> None:
    scene = _scene(tmp_path)
    odd = scene.sequences("test")[0].image_paths[4]
    write_png(odd, smooth_image(np.random.default_rng(1), (30, 40)))  # portrait
    with pytest.raises(DatasetError, match=r"frame-000004\.color\.png: resized to 32x42"):
        prepare_frames(scene, size=SIZE)
    assert not list(fc.frames_folder(scene, SIZE).glob(".*.tmp"))


def test_batch_transform_is_the_clip_transform_per_clip() -> None:
    from geoloc.data.statistics import ImageStatistics

    stats = ImageStatistics(torch.rand(3, 24, 44), torch.rand(3), torch.rand(3) + 0.5, 24, 1, "k")
    images = (torch.rand(4, 3, 3, 24, 44) * 255).to(torch.uint8)
    centre = make_transform(size=24, statistics=stats, crop="center", multiple=8)
    torch.testing.assert_close(
        BatchTransform(centre)(images), torch.stack([centre(c) for c in images]), rtol=0, atol=0
    )
    jitter = make_transform(
        size=24, statistics=stats, crop="random", multiple=8, color_jitter=(0.5, 0.5, 0.5, 0.1)
    )
    same = images[:1, :1].expand(4, 3, 3, 24, 44).contiguous()  # one frame everywhere
    torch.manual_seed(0)
    out = BatchTransform(jitter)(same)
    assert out.shape == (4, 3, 3, 24, 40)
    # one draw per clip: a clip's (identical) frames stay identical, clips differ
    assert torch.equal(out[:, 0], out[:, 1]) and torch.equal(out[:, 0], out[:, 2])
    assert not torch.equal(out[0], out[1])
    torch.manual_seed(0)
    assert torch.equal(BatchTransform(jitter)(same), out)  # drawn from torch's global generator
    plain = make_transform(size=24, statistics=stats, crop="random", multiple=8)
    crops = BatchTransform(plain)(same)
    whole = plain._normalize(same[0].float() / 255)  # (3, 3, 24, 44) before cropping
    for clip in crops:  # each clip is the normalized frames at one of the 5 offsets
        assert any(torch.equal(clip, whole[..., j : j + 40]) for j in range(5))


def test_cli_prepare_7scenes(tmp_path: Path, capsys) -> None:
    _scene(tmp_path)
    argv = ["prepare", "7scenes", "--root", str(tmp_path), "--scene", "s", "--size", str(SIZE)]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["scenes"]["s"]["frames"] == 24
    assert main(["prepare", "7scenes", "--root", str(tmp_path)]) == 1
    assert "--scene: name the 7scenes scene(s) to prepare" in capsys.readouterr().err
    assert main(["prepare", "7scenes", "--root", str(tmp_path), "--scene", "nope"]) == 1
    assert "nope" in capsys.readouterr().err
    image = read_image(tmp_path / "s" / "seq-01" / "frame-000000.color.png")
    assert image.shape == (48, 64, 3)  # the dataset itself is never touched


@pytest.mark.parametrize("dataset", ["7scenes", "robotcar"])
def test_a_size_above_the_cap_is_refused_before_any_frame_is_decoded(
    tmp_path: Path, capsys, monkeypatch, dataset: str
) -> None:
    import geoloc.data.robotcar_prepare as rp
    from tests.data.fixtures import write_robotcar

    def no_decoding(*args, **kwargs):
        raise AssertionError("a frame was decoded before the size was checked")

    monkeypatch.setattr(fc, "read_image", no_decoding)
    monkeypatch.setattr(rp, "read_raw_image", no_decoding)
    if dataset == "7scenes":
        _scene(tmp_path)
        extra = ["--scene", "s"]
    else:
        write_robotcar(tmp_path, "2014-06-26-08-53-56", 7)
        extra = []
    before = sorted(tmp_path.rglob("*"))
    size = fc.MAX_SIZE + 1
    argv = ["prepare", dataset, "--root", str(tmp_path), *extra, "--size", str(size)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"--size {size}: above the largest shorter side, {fc.MAX_SIZE} pixels" in err, err
    assert sorted(tmp_path.rglob("*")) == before
    with pytest.raises(ValueError, match=r"--size 0: must be a positive number of pixels"):
        prepare_frames(open_scene("7scenes", tmp_path, "s"), size=0) if dataset == "7scenes" else (
            rp.prepare_robotcar(tmp_path, size=0)
        )


def test_an_image_rewritten_with_its_size_and_mtime_kept_makes_the_cache_stale(
    tmp_path: Path,
) -> None:
    import cv2

    scene = _scene(tmp_path)
    image = scene.sequences("train")[0].image_paths[3]

    def write_stored(rgb: np.ndarray) -> None:  # uncompressed: the file size is fixed by W x H
        ok, data = cv2.imencode(".png", rgb[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 0])
        assert ok
        image.write_bytes(data.tobytes())

    write_stored(read_image(image))
    prepare_frames(scene, size=SIZE)
    st = image.stat()
    write_stored(smooth_image(np.random.default_rng(7), (64, 48)))
    os.utime(image, ns=(st.st_atime_ns, st.st_mtime_ns))  # as cp -p, rsync -t, tar x do
    assert (image.stat().st_size, image.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    status = fc.cache_status(scene, _all(scene), SIZE)
    assert status == {"seq-01": "stale", "seq-02": "current", "seq-03": "current"}
