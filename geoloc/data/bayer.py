"""Demosaicing raw Bayer images (Oxford RobotCar's stereo camera).

Convention: a Bayer pattern is named by its top-left 2x2 block read row by row. RobotCar's
Bumblebee stereo images are ``GBRG``::

    G B G B ...
    R G R G ...

OpenCV names its ``COLOR_Bayer**`` codes after a block shifted by one pixel down and right
(the second and third pixels of the second row, then of the third row), so ``GBRG`` data
needs ``cv2.COLOR_BayerGR2RGB``, not ``COLOR_BayerGB2RGB`` (which swaps red and blue).
tests/data/test_bayer.py checks this against a mosaicked known colour image.

Which function to use: :func:`demosaic` (RGB ``uint8 (H, W, 3)`` out).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["OPENCV_BAYER_TO_RGB", "demosaic"]

OPENCV_BAYER_TO_RGB = {
    "gbrg": cv2.COLOR_BayerGR2RGB,
    "grbg": cv2.COLOR_BayerGB2RGB,
    "rggb": cv2.COLOR_BayerBG2RGB,
    "bggr": cv2.COLOR_BayerRG2RGB,
}
"""Our pattern name (top-left block) to the OpenCV conversion code that decodes it."""


def demosaic(raw: np.ndarray, pattern: str = "gbrg") -> np.ndarray:
    """Bilinear demosaic of a single-channel ``uint8 (H, W)`` mosaic to RGB ``uint8 (H, W, 3)``."""
    code = OPENCV_BAYER_TO_RGB.get(pattern.lower())
    if code is None:
        raise ValueError(f"pattern: expected one of {sorted(OPENCV_BAYER_TO_RGB)}, got {pattern!r}")
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise ValueError(f"raw: expected a uint8 (H, W) mosaic, got {raw.dtype} {raw.shape}")
    return cv2.cvtColor(raw, code)
