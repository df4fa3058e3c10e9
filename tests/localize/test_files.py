"""Files a careless user gives: images with bytes after their end marker (a phone's "motion
photo"), images cut short, and a checkpoint that is not geoloc's."""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from geoloc import Relocalizer
from geoloc.data.errors import DatasetError
from geoloc.data.images import check_image, read_image
from geoloc.runtime.checkpoint import CheckpointError


def _png(path: Path, image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    path.write_bytes(data.tobytes())
    return data.tobytes()


def _jpeg(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return data.tobytes()


def test_bytes_after_the_end_marker_are_fine(tmp_path) -> None:
    image = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    png = _png(tmp_path / "a.png", image)
    (tmp_path / "a.png").write_bytes(png + b"trailing bytes of another tool")
    assert np.array_equal(read_image(tmp_path / "a.png"), image[..., ::-1])
    assert check_image(tmp_path / "a.png") == (64, 48)
    jpeg = _jpeg(image)
    motion = tmp_path / "motion.jpg"  # a phone's "motion photo": a video after the EOI
    motion.write_bytes(jpeg + b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 40)
    assert read_image(motion).shape == (48, 64, 3)
    assert check_image(motion) == (64, 48)


def test_truncated_images_are_still_refused(tmp_path) -> None:
    image = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    png = _png(tmp_path / "a.png", image)
    (tmp_path / "cut.png").write_bytes(png[: len(png) - 40] + b"x" * 20)
    with pytest.raises(DatasetError, match="truncated PNG"):
        read_image(tmp_path / "cut.png")
    with pytest.raises(DatasetError, match="truncated PNG"):
        check_image(tmp_path / "cut.png")
    jpeg = _jpeg(image)
    # a cut JPEG whose metadata holds a thumbnail: an end marker that is not the image's
    thumbnail = _jpeg(image[:8, :8])
    app1 = b"\xff\xe1" + (len(thumbnail) + 2).to_bytes(2, "big") + thumbnail
    with_thumbnail = jpeg[:2] + app1 + jpeg[2:]
    assert read_image(_write(tmp_path / "thumb.jpg", with_thumbnail)).shape == (48, 64, 3)
    cut = _write(tmp_path / "cut.jpg", with_thumbnail[: len(with_thumbnail) // 2])
    for check in (read_image, check_image):
        with pytest.raises(DatasetError, match="truncated JPEG"):
            check(cut)


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_a_garbage_checkpoint_gets_no_unsafe_advice(tmp_path) -> None:
    pickled = tmp_path / "pickled.pt"
    pickled.write_bytes(pickle.dumps({"model": argparse.Namespace(x=1)}))
    saved = tmp_path / "saved.pt"
    torch.save({"model": argparse.Namespace(x=1)}, saved)
    for file in (pickled, saved):
        with pytest.raises(CheckpointError) as err:
            Relocalizer.from_checkpoint(file)
        assert f"checkpoint {file}: not a geoloc checkpoint" in str(err.value)
        assert "weights_only" not in str(err.value) and "will likely succeed" not in str(err.value)
