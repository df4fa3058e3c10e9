"""What a frame may be: uint8 0-255 or float in [0, 1], finite, not empty; the rest is refused
naming the frame, and a refused frame leaves a stream's state and its fixed-lag PGO alone."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoloc import Relocalizer
from geoloc.data.images import read_image
from geoloc.localize.frames import list_images
from geoloc.runtime.checkpoint import CheckpointError


def _frames(sequence_dir: Path) -> list[np.ndarray]:
    return [read_image(p) for p in list_images(sequence_dir)]


def _chw(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(image).permute(2, 0, 1).contiguous()


def test_uint8_and_unit_floats_are_the_same_frame(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    image = _frames(sequence_dir)[0]
    want = reloc.prepare(image, 0)
    as_float = image.astype(np.float32) / 255
    for frame in (_chw(image), torch.from_numpy(as_float).permute(2, 0, 1), as_float):
        torch.testing.assert_close(reloc.prepare(frame, 0), want, atol=1e-7, rtol=0)


@pytest.mark.parametrize(
    ("make", "found"),
    [
        (lambda im: _chw(im).float(), r"float32 values from \S+ to \d{2,3}"),  # 0-255 as float
        (lambda im: _chw(im).int(), "int32"),
        (lambda im: _chw(im) > 128, "bool"),
        (lambda im: _chw(im).float() / 255 - 1.0, r"float32 values from -"),
        (lambda im: im.astype(np.int32), "int32"),
        (lambda im: im.astype(np.float64), r"float64 values from \S+ to \d{2,3}"),
        (lambda im: im.astype(np.uint16), "uint16"),
    ],
)
def test_frames_of_another_type_or_range_are_refused(lsg_run, sequence_dir, make, found) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir)
    bad = make(frames[2])
    with pytest.raises(ValueError, match=rf"frame 7: .*{found}") as err:
        reloc.prepare(bad, 7)
    assert "uint8 0-255 or float in [0, 1]" in str(err.value)
    result = reloc.stream().push(bad, source="cam")
    assert not result.ok and result.error.startswith("frame cam: ")
    with pytest.raises(ValueError, match=rf"frame 2: .*{found}"):
        reloc.localize([*frames[:2], bad, *frames[3:]])


@pytest.mark.parametrize(("mode", "pgo"), [("carried", False), ("window", True)])
def test_a_non_finite_frame_fails_and_leaves_the_stream_alone(
    lsg_run, sequence_dir, mode, pgo
) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir)
    poisoned = _chw(frames[3]).float() / 255
    poisoned[1, 5, 7] = float("nan")
    poisoned[0, 0, 0] = float("inf")
    session = reloc.stream(mode=mode, pgo=pgo)
    got = [session.push(f) for f in frames[:3]]
    bad = session.push(poisoned)
    got += [session.push(f) for f in frames[3:]]
    assert not bad.ok and bad.pose is None
    assert "frame 3: 2 of " in bad.error and "values are NaN or infinite" in bad.error
    clean = reloc.stream(mode=mode, pgo=pgo)
    want = [clean.push(f) for f in frames]
    for a, b in zip(got, want, strict=True):
        assert a.ok and torch.equal(a.pose.tensor(), b.pose.tensor())
    with pytest.raises(ValueError, match=r"frame 3: 2 of \d+ values are NaN or infinite"):
        reloc.localize([*frames[:3], poisoned, *frames[4:]])


def test_an_empty_frame_is_a_failed_frame(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    session = reloc.stream()
    for empty in (np.zeros((0, 0, 3), np.uint8), torch.zeros(3, 0, 5)):
        result = session.push(empty)
        assert not result.ok and "no pixels" in result.error
    assert session.push(_frames(sequence_dir)[0]).ok


def test_a_first_frame_of_another_size_but_the_training_aspect_does_not_lock_the_size(
    lsg_run, sequence_dir
) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = _frames(sequence_dir)
    big = cv2.resize(frames[0], (128, 96), interpolation=cv2.INTER_LINEAR)
    session = reloc.stream()
    got = [session.push(big), *(session.push(f) for f in frames[1:10])]
    assert all(f.ok for f in got), [f.error for f in got if not f.ok]
    # offline too: frames of one clip may differ in size when they resize to one size
    assert len(reloc.localize([big, *frames[1:]])) == len(frames)


def test_frames_of_one_clip_that_differ_name_the_odd_one(lsg_run, sequence_dir) -> None:
    reloc = Relocalizer.from_checkpoint(lsg_run)
    frames = [reloc.prepare(f, i) for i, f in enumerate(_frames(sequence_dir)[:3])]
    frames[1] = frames[1][:, :, :40]  # another aspect ratio, past prepare's check
    with pytest.raises(ValueError, match=r"frame b\.png: 40x48 pixels .*frame a\.png is 64x48"):
        reloc.to_input(frames, ["a.png", "b.png", "c.png"])


def test_a_checkpoint_with_nan_weights_is_named(lsg_run, tmp_path) -> None:
    file = Path(shutil.copy(lsg_run / "last.pt", tmp_path / "nan.pt"))
    ckpt = torch.load(file, weights_only=True)
    name = next(k for k, v in ckpt["model"].items() if v.is_floating_point() and v.numel() > 4)
    ckpt["model"][name].view(-1)[:3] = float("nan")
    torch.save(ckpt, file)
    with pytest.raises(CheckpointError, match=rf"checkpoint {file}: .*{name}.*3 of \d+"):
        Relocalizer.from_checkpoint(file)


def test_non_finite_poses_from_finite_weights_name_the_checkpoint(
    lsg_run, sequence_dir, tmp_path
) -> None:
    # weights finite but huge: the network's poses overflow (before the fix, test-time PGO said
    # "prior: N of M values are NaN or infinite", naming neither a frame nor the checkpoint)
    file = Path(shutil.copy(lsg_run / "last.pt", tmp_path / "huge.pt"))
    ckpt = torch.load(file, weights_only=True)
    for name in ("global_head.fc.weight", "global_head.fc_translation.weight"):
        ckpt["model"][name].fill_(1e30)
    torch.save(ckpt, file)
    reloc = Relocalizer.from_checkpoint(file, pgo=True)
    frames = _frames(sequence_dir)
    with pytest.raises(
        ValueError,
        match=rf"checkpoint {file}: the network's poses are NaN or infinite for \d+ frames "
        r"\(the first: 0",
    ):
        reloc.localize(frames)
    result = reloc.stream(pgo=True).push(frames[0], source="f0.png")
    assert (
        not result.ok
        and f"frame f0.png: the network's pose is NaN or infinite (checkpoint {file})"
        in result.error
    )
