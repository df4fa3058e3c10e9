"""Local features of an image at the map's working size: keypoints and descriptors (OpenCV).

Conventions: images are RGB ``uint8 (H, W, 3)`` (or grey ``(H, W)``); keypoints are pixel
coordinates ``(u, v)`` ``float32 (N, 2)`` with OpenCV's pixel centres at the working size;
descriptors are ``uint8 (N, D)``: SIFT's 128 values (OpenCV computes them as integers 0-255
already, so ``uint8`` loses nothing) or ORB's 32 bytes (binary, compared by Hamming distance).
Every image is first resized so that its shorter side is ``shorter_side`` pixels (area
interpolation), for the map frames and the query frames alike, so both are seen at one scale.

Which function to use: :class:`FeatureOptions` (what is recorded in a map's manifest), then
:func:`working_size` and :func:`extract`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import cv2
import numpy as np

__all__ = [
    "FEATURE_KINDS",
    "FeatureOptions",
    "Features",
    "extract",
    "resize_to_working",
    "working_size",
]

FEATURE_KINDS = ("sift", "orb")


@dataclass(frozen=True)
class FeatureOptions:
    """Which detector and its parameters; ``max_features`` caps the strongest keypoints kept."""

    kind: Literal["sift", "orb"] = "sift"
    shorter_side: int = 120
    max_features: int = 400
    sift_contrast_threshold: float = 0.02
    sift_edge_threshold: float = 10.0
    sift_sigma: float = 1.6
    orb_fast_threshold: int = 10
    orb_patch_size: int = 15  # also ORB's edge threshold: small images lose less border

    def __post_init__(self) -> None:
        if self.kind not in FEATURE_KINDS:
            raise ValueError(
                f"features: expected one of {', '.join(FEATURE_KINDS)}, got {self.kind!r}"
            )
        if self.shorter_side < 16:
            raise ValueError(
                f"features.shorter_side: expected >= 16 pixels, got {self.shorter_side}"
            )
        if self.max_features < 8:
            raise ValueError(f"features.max_features: expected >= 8, got {self.max_features}")

    def record(self) -> dict[str, Any]:
        """The options as JSON values."""
        return asdict(self)

    @property
    def norm(self) -> int:
        """OpenCV's distance for these descriptors."""
        return cv2.NORM_L2 if self.kind == "sift" else cv2.NORM_HAMMING


@dataclass(frozen=True)
class Features:
    """Keypoints ``float32 (N, 2)`` and descriptors ``uint8 (N, D)`` at the working size."""

    keypoints: np.ndarray
    descriptors: np.ndarray


def working_size(width: int, height: int, shorter_side: int) -> tuple[int, int]:
    """``(width, height)`` with the shorter side ``shorter_side`` and the aspect kept."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}x{height} is not positive")
    s = shorter_side / min(width, height)
    return max(1, round(width * s)), max(1, round(height * s))


def resize_to_working(image: np.ndarray, shorter_side: int) -> np.ndarray:
    """The image at the working size, grey ``uint8 (h, w)``."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(
            f"image: expected uint8 (H, W) or (H, W, 3) RGB, got {image.dtype} {image.shape}"
        )
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    size = working_size(grey.shape[1], grey.shape[0], shorter_side)
    if size != (grey.shape[1], grey.shape[0]):
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    return grey


_DETECTORS: dict[FeatureOptions, Any] = {}


def _detector(o: FeatureOptions) -> Any:
    if o not in _DETECTORS:
        if o.kind == "sift":
            _DETECTORS[o] = cv2.SIFT_create(  # type: ignore[attr-defined]
                nfeatures=o.max_features,
                contrastThreshold=o.sift_contrast_threshold,
                edgeThreshold=o.sift_edge_threshold,
                sigma=o.sift_sigma,
            )
        else:
            _DETECTORS[o] = cv2.ORB_create(  # type: ignore[attr-defined]
                nfeatures=o.max_features,
                fastThreshold=o.orb_fast_threshold,
                edgeThreshold=o.orb_patch_size,
                patchSize=o.orb_patch_size,
            )
    return _DETECTORS[o]


def extract(grey: np.ndarray, options: FeatureOptions) -> Features:
    """Keypoints and descriptors of a grey working-size image (:func:`resize_to_working`)."""
    kps, desc = _detector(options).detectAndCompute(grey, None)
    d = 128 if options.kind == "sift" else 32
    if desc is None or not kps:
        return Features(np.zeros((0, 2), np.float32), np.zeros((0, d), np.uint8))
    xy = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
    if options.kind == "sift":
        desc = np.clip(np.rint(desc), 0, 255)
    return Features(xy, desc.astype(np.uint8))
