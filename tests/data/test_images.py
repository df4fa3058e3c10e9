"""Cheap image checks (header size, end marker) and decoding errors, for PNG and JPEG."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from geoloc.data import DatasetError
from geoloc.data.images import check_image, read_image, read_raw_image, short_side_size


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_size_from_header_and_truncation(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(37, 53, 3), dtype=np.uint8)
    path = tmp_path / f"a{suffix}"
    assert cv2.imwrite(str(path), image)
    assert check_image(path) == (53, 37)
    assert read_image(path).shape == (37, 53, 3)
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(DatasetError, match=rf"a\{suffix}: truncated"):
        check_image(path)
    with pytest.raises(DatasetError, match=rf"a\{suffix}: truncated"):
        read_image(path)


def test_jpeg_with_large_metadata(tmp_path: Path) -> None:
    path = tmp_path / "big.jpg"
    ok, data = cv2.imencode(".jpg", np.full((20, 30, 3), 128, np.uint8))
    assert ok
    data = data.tobytes()
    app = b"\xff\xe1" + (70_000 // 2).to_bytes(2, "big") + b"\0" * (70_000 // 2 - 2)
    # Two 35 kB APP1 segments push the frame header past the first 64 KiB.
    path.write_bytes(data[:2] + app + app + data[2:])
    assert check_image(path) == (30, 20)


def test_missing_empty_and_wrong_kind(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.png: image file is missing"):
        check_image(tmp_path / "nope.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"empty\.png: image file is empty"):
        read_image(tmp_path / "empty.png")
    colour = tmp_path / "colour.png"
    assert cv2.imwrite(str(colour), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"colour\.png: expected a single-channel"):
        read_raw_image(colour)


def test_short_side_size_matches_kornia_rule() -> None:
    assert short_side_size(640, 480, 256) == (341, 256)
    assert short_side_size(480, 640, 256) == (256, 341)
    assert short_side_size(1280, 960, 256) == (341, 256)
