"""Clip windowing: training clips stay inside sequences, evaluation covers each frame once."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch.utils.data import DataLoader

from geoloc.data import ClipDataset, DatasetError, eval_windows, open_scene, train_starts
from geoloc.data.sequence import Sequence
from tests.data.fixtures import write_7scenes


def _fake_sequence(name: str, n: int) -> Sequence:
    poses = pp.SE3(
        torch.cat(
            [
                torch.arange(n, dtype=torch.float64)[:, None].repeat(1, 3),
                torch.tensor([[0.0, 0.0, 0.0, 1.0]]).repeat(n, 1).double(),
            ],
            1,
        )
    )
    paths = [Path(f"/nonexistent/{name}/{i}.png") for i in range(n)]
    return Sequence(name, paths, poses, torch.arange(n) * 10, Path(f"/nonexistent/{name}"))


@given(st.integers(1, 60), st.integers(1, 9), st.integers(1, 4))
def test_eval_windows_cover_every_frame_once(length: int, steps: int, skip: int) -> None:
    if length < steps * skip:
        with pytest.raises(ValueError, match="does not fit"):
            eval_windows(length, steps, skip)
        return
    clips, assignment = eval_windows(length, steps, skip)
    assert all(len(c) == steps for c in clips)
    for c in clips:  # frames of a clip are skip apart and inside the sequence
        assert all(b - a == skip for a, b in pairwise(c))
        assert 0 <= c[0] and c[-1] < length
    # Every frame is assigned exactly one (clip, slot) that really holds it ...
    assert assignment.shape == (length, 2)
    for i, (c, slot) in enumerate(assignment):
        assert clips[c][slot] == i
    # ... and it is the first clip containing it.
    for i in range(length):
        first = next(c for c, clip in enumerate(clips) if i in clip)
        assert assignment[i, 0] == first
    # Non-overlapping except the shifted last clip of each residue class.
    assert len(clips) == sum(-(-len(range(r, length, skip)) // steps) for r in range(skip))


@given(st.integers(1, 40), st.integers(1, 8), st.integers(1, 4), st.booleans())
def test_train_starts_stay_inside(length: int, steps: int, skip: int, random_skip: bool) -> None:
    starts = train_starts(length, steps, skip, random_skip)
    k = 1 if random_skip else skip
    for s in starts:
        assert s + (steps - 1) * k <= length - 1
    assert len(starts) == max(0, length - (steps - 1) * k)


def test_dataset_never_crosses_sequences_and_random_skip_fits() -> None:
    seqs = [_fake_sequence("a", 12), _fake_sequence("b", 9)]
    ds = ClipDataset(seqs, steps=4, skip=3, random_skip=True)
    assert len(ds) == (12 - 3) + (9 - 3)
    torch.manual_seed(0)
    seen_skips = set()
    for k in range(len(ds)):
        for _ in range(5):
            q, idx = ds.clip_indices(k)
            n = len(seqs[q])
            assert 0 <= idx[0] and idx[-1] < n
            d = np.diff(idx)
            assert (d == d[0]).all() and 1 <= d[0] <= 3
            seen_skips.add(int(d[0]))
    assert seen_skips == {1, 2, 3}
    fixed = ClipDataset([seqs[0], _fake_sequence("c", 10)], steps=4, skip=3)
    assert len(fixed) == (12 - 9) + (10 - 9)
    assert all(np.diff(fixed.clip_indices(k)[1]).tolist() == [3, 3, 3] for k in range(len(fixed)))


def test_short_sequence_is_an_error() -> None:
    with pytest.raises(DatasetError, match="'b' has 3 frames"):
        ClipDataset([_fake_sequence("a", 10), _fake_sequence("b", 3)], steps=4)
    with pytest.raises(DatasetError, match=r"nonexistent/b.*does not fit"):
        ClipDataset([_fake_sequence("a", 10), _fake_sequence("b", 3)], steps=4, mode="eval")


def test_bad_arguments() -> None:
    seqs = [_fake_sequence("a", 10)]
    with pytest.raises(ValueError, match="steps"):
        ClipDataset(seqs, steps=0)
    with pytest.raises(ValueError, match="skip"):
        ClipDataset(seqs, skip=0)
    with pytest.raises(ValueError, match="mode"):
        ClipDataset(seqs, mode="val")
    with pytest.raises(ValueError, match="random_skip"):
        ClipDataset(seqs, steps=3, random_skip=True, mode="eval")
    with pytest.raises(ValueError, match="unique"):
        ClipDataset([_fake_sequence("a", 10), _fake_sequence("a", 10)], steps=3)
    with pytest.raises(ValueError, match="only for mode='eval'"):
        ClipDataset(seqs, steps=3).eval_assignment()


def test_items_and_default_collation(tmp_path: Path) -> None:
    truth = write_7scenes(
        tmp_path, "chess", {"seq-01": 9, "seq-02": 8, "seq-03": 3}, train=[3], test=[1, 2]
    )
    scene = open_scene("7scenes", tmp_path, "chess")
    ds = ClipDataset(scene.sequences("test"), steps=3, mode="eval")
    item = ds[len(ds) - 1]
    assert item["images"].shape == (3, 3, 24, 32) and item["images"].dtype == torch.float32
    assert item["sequence"] == "seq-02"
    assert item["indices"].tolist() == [5, 6, 7]  # 8 frames: clips 0-2, 3-5, then 5-7 shifted back
    assert item["stamps"].tolist() == [5, 6, 7]
    np.testing.assert_allclose(item["poses"][:, :3].numpy(), truth["seq-02"][5:8, :3], atol=1e-6)
    batch = next(iter(DataLoader(ds, batch_size=2)))
    assert batch["images"].shape == (2, 3, 3, 24, 32)
    assert batch["sequence"] == ["seq-01", "seq-01"]
    assert batch["poses"].shape == (2, 3, 7)
    assign = ds.eval_assignment()
    assert list(assign) == ["seq-01", "seq-02"]
    # Frames 5 of seq-02 comes from its second clip (the first containing it), frames 6, 7 from the last.
    first_b = len(eval_windows(9, 3)[0])
    assert assign["seq-02"][5].tolist() == [first_b + 1, 2]
    assert assign["seq-02"][6].tolist() == [first_b + 2, 1]
    # Every prediction slot points at the right frame.
    for name, table in assign.items():
        for i, (c, slot) in enumerate(table.tolist()):
            it = ds[c]
            assert it["sequence"] == name and int(it["indices"][slot]) == i


def test_unreadable_image_is_named(tmp_path: Path) -> None:
    write_7scenes(tmp_path, "chess", {"seq-01": 5, "seq-02": 5}, train=[1], test=[2])
    bad = tmp_path / "chess" / "seq-01" / "frame-000002.color.png"
    bad.write_bytes(bad.read_bytes()[:40])
    ds = ClipDataset(open_scene("7scenes", tmp_path, "chess").sequences("train"), steps=5)
    with pytest.raises(DatasetError, match=r"frame-000002\.color\.png: truncated PNG"):
        ds[0]
