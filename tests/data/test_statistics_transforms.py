"""Image statistics (values, cache) and clip transforms (sizes, shared crop, normalization)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoloc.data import ClipDataset, compute_statistics, make_transform, open_scene
from geoloc.data.images import read_image
from geoloc.data.transforms import resize_short_side
from tests.data.fixtures import write_7scenes


@pytest.fixture
def scene(tmp_path: Path):
    write_7scenes(tmp_path, "chess", {"seq-01": 5, "seq-02": 4}, train=[1], test=[2], size=(40, 30))
    return open_scene("7scenes", tmp_path, "chess")


def test_statistics_values_at_native_size(scene) -> None:
    train = scene.sequences("train")
    stats = compute_statistics(train, size=None)
    images = np.stack([read_image(p) for p in train[0].image_paths]).astype(np.float64) / 255
    np.testing.assert_allclose(
        stats.mean_image.numpy(), images.mean(0).transpose(2, 0, 1), atol=1e-6
    )
    np.testing.assert_allclose(stats.channel_mean.numpy(), images.mean((0, 1, 2)), atol=1e-6)
    np.testing.assert_allclose(stats.channel_std.numpy(), images.std((0, 1, 2)), atol=1e-5)
    assert stats.frames == 5


def test_statistics_are_cached_by_image_list_and_size(scene, tmp_path: Path, monkeypatch) -> None:
    train = scene.sequences("train")
    cache = tmp_path / "run"
    first = compute_statistics(train, size=16, cache_dir=cache)
    assert first.mean_image.shape == (3, 16, 21)
    (path,) = cache.glob("image_stats-*.npz")

    def no_reading(path):
        raise AssertionError(f"{path} read although the statistics are cached")

    # Unchanged images: the cached result, without reading a single image.
    monkeypatch.setattr("geoloc.data.statistics.read_image", no_reading)
    again = compute_statistics(train, size=16, cache_dir=cache)
    torch.testing.assert_close(again.mean_image, first.mean_image)
    assert again.key == first.key
    monkeypatch.undo()
    # Another size is another key (and so reads the images) ...
    other_size = compute_statistics(train, size=12, cache_dir=cache)
    assert other_size.key != first.key and other_size.mean_image.shape == (3, 12, 16)
    # ... and so is an image rewritten in place: never a stale cache.
    victim = train[0].image_paths[0]
    victim.write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"frame-000000\.color\.png"):
        compute_statistics(train, size=16, cache_dir=cache)
    test = scene.sequences("test")
    other = compute_statistics(test, size=16, cache_dir=cache)
    assert other.key != first.key and len(list(cache.glob("image_stats-*.npz"))) == 3
    assert path.is_file()


def test_missing_image_is_named(scene, tmp_path: Path) -> None:
    train = scene.sequences("train")
    victim = train[0].image_paths[1]
    victim.unlink()
    with pytest.raises(ValueError, match=rf"{victim.name}: cannot read the image"):
        compute_statistics(train, size=16, cache_dir=tmp_path / "cache")


def test_unwritable_cache_is_a_warning(scene, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")  # a cache folder below a file cannot be made, even by root
    with pytest.warns(UserWarning, match=r"could not cache image statistics"):
        stats = compute_statistics(scene.sequences("train"), size=16, cache_dir=blocker / "c")
    assert stats.frames == 5 and not list(tmp_path.glob("**/image_stats-*"))


def test_transform_shapes_and_shared_crop(scene) -> None:
    stats = compute_statistics(scene.sequences("train"), size=64)
    frame = torch.randint(0, 256, (1, 3, 30, 40), dtype=torch.uint8)
    clip = frame.repeat(4, 1, 1, 1)
    t = make_transform(size=64, normalization="mean_image", statistics=stats, crop="random")
    for _ in range(5):
        out = t(clip)
        assert out.shape == (4, 3, 64, 64) and out.dtype == torch.float32  # 85x64 -> 64x64
        # One crop offset and one jitter draw per clip: identical frames stay identical.
        assert torch.equal(out[0], out[3])
    plain = make_transform(size=64, normalization="none", crop="center")
    jitter = make_transform(
        size=64, normalization="none", crop="center", color_jitter=(0.5, 0.5, 0.5, 0.1)
    )
    out = jitter(clip)
    assert torch.equal(out[0], out[2])
    assert (out[0] - plain(clip)[0]).abs().mean() > 1e-3


def test_mean_image_and_channel_normalization(scene) -> None:
    stats = compute_statistics(scene.sequences("train"), size=None)
    x = torch.from_numpy(read_image(scene.sequences("train")[0].image_paths[1])).permute(2, 0, 1)[
        None
    ]
    mean_t = make_transform(size=None, statistics=stats, crop="none")
    expected = x.float() / 255 - stats.mean_image[None]
    torch.testing.assert_close(mean_t(x), expected)
    chan = make_transform(size=None, normalization="channel", statistics=stats, crop="none")
    expected = (x.float() / 255 - stats.channel_mean[:, None, None]) / stats.channel_std[
        :, None, None
    ]
    torch.testing.assert_close(chan(x), expected)
    centre = make_transform(size=None, statistics=stats, crop="center", multiple=8)
    torch.testing.assert_close(centre(x), mean_t(x)[..., 3:27, :])  # 30x40 -> 24x40


def test_transform_argument_errors(scene) -> None:
    stats = compute_statistics(scene.sequences("train"), size=64)
    with pytest.raises(ValueError, match="statistics: required"):
        make_transform(normalization="channel")
    with pytest.raises(ValueError, match="computed at size 64"):
        make_transform(size=256, statistics=stats)
    with pytest.raises(ValueError, match="normalization"):
        make_transform(normalization="imagenet", statistics=stats)
    with pytest.raises(ValueError, match="crop"):
        make_transform(size=64, statistics=stats, crop="left")
    with pytest.raises(ValueError, match="smaller than multiple"):
        make_transform(size=16, normalization="none")(torch.zeros(1, 3, 30, 40, dtype=torch.uint8))


def test_dataset_with_transform(scene) -> None:
    stats = compute_statistics(scene.sequences("train"), size=64)
    t = make_transform(size=64, statistics=stats, crop="center")
    ds = ClipDataset(scene.sequences("test"), steps=4, transform=t, mode="eval")
    item = ds[0]
    assert item["images"].shape == (4, 3, 64, 64)
    # Centred crop of 85 -> 64 columns starts at column 10.
    raw = torch.from_numpy(
        np.stack([read_image(p) for p in scene.sequences("test")[0].image_paths])
    )
    x = resize_short_side(raw.permute(0, 3, 1, 2).float() / 255, 64) - stats.mean_image[None]
    torch.testing.assert_close(item["images"], x[..., 10:74])
