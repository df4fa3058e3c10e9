"""OpenCV's Bayer code naming against a GBRG mosaic of a known colour image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from geoloc.data.bayer import OPENCV_BAYER_TO_RGB, demosaic
from tests.data.fixtures import mosaic_gbrg


def _smooth_colour(h: int = 48, w: int = 64) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    r = 40 + 160 * x / w
    g = 90 + 60 * y / h
    b = 220 - 150 * (x + y) / (w + h)
    return np.stack([r, g, b], axis=-1).round().astype(np.uint8)


def test_gbrg_mosaic_is_recovered() -> None:
    rgb = _smooth_colour()
    out = demosaic(mosaic_gbrg(rgb), "gbrg")
    inner = (slice(2, -2), slice(2, -2))
    err = np.abs(out[inner].astype(int) - rgb[inner].astype(int))
    assert err.max() <= 2  # bilinear demosaicing of a linear ramp is exact up to rounding


def test_opencv_names_are_shifted() -> None:
    # The "obvious" code for GBRG swaps red and blue: that is the naming trap.
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 100, 30
    raw = mosaic_gbrg(rgb)
    assert OPENCV_BAYER_TO_RGB["gbrg"] == cv2.COLOR_BayerGR2RGB
    np.testing.assert_array_equal(demosaic(raw)[8, 8], [200, 100, 30])
    np.testing.assert_array_equal(cv2.cvtColor(raw, cv2.COLOR_BayerGB2RGB)[8, 8], [30, 100, 200])


def test_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="pattern"):
        demosaic(np.zeros((4, 4), np.uint8), "xyzw")
    with pytest.raises(ValueError, match="raw"):
        demosaic(np.zeros((4, 4, 3), np.uint8))
