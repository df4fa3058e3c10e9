"""Frames held in memory: the same numbers as decoding and resizing each clip, within a bound."""

from __future__ import annotations

import pytest
import torch

from geoloc.data import ClipDataset, compute_statistics, make_transform, open_scene, preload_frames
from geoloc.data.memframes import resized_bytes
from geoloc.data.synth import SynthConfig, synthesize_scene


@pytest.fixture(scope="module")
def sequences(tmp_path_factory: pytest.TempPathFactory) -> list:
    root = tmp_path_factory.mktemp("mem")
    # 80x60 resized to shorter side 32: a real (antialiased) resize, not a copy
    synthesize_scene(
        root, SynthConfig(name="m", size=(80, 60), train_seqs=2, test_seqs=1, val_seqs=0, frames=9)
    )
    return open_scene("7scenes", root, "m").sequences("train")


@pytest.mark.parametrize("crop", ["center", "random"])
def test_clips_from_memory_are_bit_identical_to_decoded_clips(sequences: list, crop: str) -> None:
    stats = compute_statistics(sequences, size=32)
    transform = make_transform(size=32, statistics=stats, crop=crop)
    held = preload_frames(sequences, 32, limit_bytes=2**30)
    assert held is not None and held.frames["seq-01"].shape == (9, 3, 32, 42)
    kw = {"steps": 3, "skip": 2, "transform": transform}
    decoded, memory = ClipDataset(sequences, **kw), ClipDataset(sequences, frames=held, **kw)
    for k in range(len(decoded)):
        torch.manual_seed(k)  # the random crop draws the same offset in both
        a = decoded[k]
        torch.manual_seed(k)
        b = memory[k]
        assert torch.equal(a["images"], b["images"]) and torch.equal(a["poses"], b["poses"])


def test_frames_that_do_not_fit_are_not_held(sequences: list) -> None:
    need = resized_bytes(sequences, 32)
    assert need == 18 * 3 * 32 * 42 * 4
    assert preload_frames(sequences, 32, limit_bytes=need - 1) is None
    assert preload_frames(sequences, 32, limit_bytes=0) is None
    held = preload_frames(sequences, 32, limit_bytes=need)
    assert held is not None and held.nbytes == need


def test_reading_never_aliases_the_store(sequences: list) -> None:
    held = preload_frames(sequences, 32, limit_bytes=2**30)
    assert held is not None
    clip = held.read("seq-01", [0, 1])
    clip.zero_()
    assert held.frames["seq-01"][:2].abs().sum() > 0
    with pytest.raises(ValueError, match="float32, not uint8"):
        ClipDataset(sequences, frames=held, as_uint8=True)
