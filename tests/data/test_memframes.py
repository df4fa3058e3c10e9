"""Frames held in memory: the same numbers as decoding and resizing each clip, within a bound."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import pytest
import torch

from geoloc.data import (
    ClipDataset,
    FramePool,
    compute_statistics,
    make_transform,
    open_scene,
    preload_frames,
)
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


def test_a_pool_decodes_each_sequence_once(sequences: list) -> None:
    pool = FramePool()
    first = preload_frames(sequences, 32, limit_bytes=2**30, pool=pool)
    again = preload_frames(sequences, 32, limit_bytes=2**30, pool=pool)
    alone = preload_frames(sequences, 32, limit_bytes=2**30)
    assert first is not None and again is not None and alone is not None
    assert pool.decoded == len(sequences)
    for name, frames in alone.frames.items():
        assert again.frames[name] is first.frames[name]
        assert torch.equal(frames, again.frames[name])
    preload_frames(sequences, 24, limit_bytes=2**30, pool=pool)  # another size: decoded anew
    assert pool.decoded == 2 * len(sequences)


def test_a_pool_still_bounds_each_run(sequences: list) -> None:
    pool = FramePool()
    need = resized_bytes(sequences, 32)
    assert preload_frames(sequences, 32, limit_bytes=need, pool=pool) is not None
    assert preload_frames(sequences, 32, limit_bytes=need - 1, pool=pool) is None
    assert preload_frames(sequences[:1], 32, limit_bytes=need // 2, pool=pool) is not None
    assert pool.decoded == len(sequences)


def test_a_pool_decodes_a_changed_file_again(tmp_path: Path) -> None:
    synthesize_scene(
        tmp_path,
        SynthConfig(name="c", size=(40, 30), train_seqs=1, test_seqs=1, val_seqs=0, frames=4),
    )
    seqs = open_scene("7scenes", tmp_path, "c").sequences("train")
    pool = FramePool()
    before = preload_frames(seqs, 16, limit_bytes=2**30, pool=pool)
    path = seqs[0].image_paths[2]
    image = cv2.imread(str(path))
    st = path.stat()
    cv2.imwrite(str(path), 255 - image)
    # a filesystem with coarse timestamps could keep the old time: the file is a second newer
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    after = preload_frames(seqs, 16, limit_bytes=2**30, pool=pool)
    assert before is not None and after is not None and pool.decoded == 2
    name = seqs[0].name
    assert torch.equal(after.frames[name][:2], before.frames[name][:2])
    assert not torch.equal(after.frames[name][2], before.frames[name][2])
    assert torch.equal(after.frames[name], preload_frames(seqs, 16, limit_bytes=2**30).frames[name])
