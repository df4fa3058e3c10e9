"""Image statistics of a training split, computed once and cached.

Two normalizations are supported (:func:`geoloc.data.make_transform`):

- the per-scene pixel-wise mean image, subtracted from every frame (the paper);
- per-channel mean and standard deviation (MapNet).

Both are computed in one pass over the images, each first resized so its shorter side is
``size`` exactly as the transforms resize it, in units of ``[0, 1]`` intensities. The
result is cached as ``image_stats-<key>.npz`` in ``cache_dir`` (the scene's cache folder or
a run folder), keyed by a hash of ``size`` and of the images' paths in order, file sizes and
modification times; a cache file with another key is never used, and a cache folder that
cannot be written is a warning, not an error (the statistics are still returned). The mean image needs all resized images to share one size.
With ``frames`` (the frame cache, :mod:`geoloc.data.framecache`) the frames are read from
it instead of decoded: the same frames rounded to 8 bits after resizing, so those statistics
are kept under a key of their own.

Which function to use: :func:`compute_statistics`.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from geoloc.data.errors import DatasetError
from geoloc.data.framecache import FrameStore
from geoloc.data.images import read_image
from geoloc.data.scene import image_list_key
from geoloc.data.sequence import Sequence
from geoloc.data.transforms import resize_short_side
from geoloc.io import atomic_open

__all__ = ["ImageStatistics", "compute_statistics"]


@dataclass(frozen=True)
class ImageStatistics:
    """``mean_image`` float32 ``(3, H, W)``; ``channel_mean``, ``channel_std`` float32 ``(3,)``."""

    mean_image: torch.Tensor
    channel_mean: torch.Tensor
    channel_std: torch.Tensor
    size: int | None
    frames: int
    key: str


def _key(sequences: list[Sequence], size: int | None, cached: bool) -> str:
    extra = " from the frame cache" if cached else ""
    return image_list_key(sequences, f"image-statistics size={size}{extra}")


def _load(path: Path, key: str) -> ImageStatistics | None:
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            if str(z["key"]) != key:
                return None
            return ImageStatistics(
                torch.from_numpy(z["mean_image"]),
                torch.from_numpy(z["channel_mean"]),
                torch.from_numpy(z["channel_std"]),
                None if int(z["size"]) < 0 else int(z["size"]),
                int(z["frames"]),
                key,
            )
    except (OSError, ValueError, KeyError) as err:
        raise DatasetError(path, f"corrupt statistics cache ({err}); delete it") from None


def _save(path: Path, stats: ImageStatistics) -> None:
    with atomic_open(path, "wb") as f:
        np.savez(
            f,
            key=np.array(stats.key),
            mean_image=stats.mean_image.numpy(),
            channel_mean=stats.channel_mean.numpy(),
            channel_std=stats.channel_std.numpy(),
            size=np.array(-1 if stats.size is None else stats.size),
            frames=np.array(stats.frames),
        )


def _cached_sums(
    sequences: list[Sequence], frames: FrameStore
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Sum and per-channel sum of squares (float64) of every cached frame, and the count."""
    total: torch.Tensor | None = None
    total_sq = torch.zeros(3, dtype=torch.float64)
    count = 0
    for seq in sequences:
        for start in range(0, len(seq), 64):
            chunk = frames.read(seq.name, list(range(start, min(start + 64, len(seq)))))
            x = torch.from_numpy(chunk).permute(0, 3, 1, 2).to(torch.float64) / 255.0
            if total is None:
                total = torch.zeros_like(x[0])
            elif x.shape[1:] != total.shape:
                raise DatasetError(
                    seq.image_paths[start],
                    f"cached at {tuple(x.shape[2:])}, other frames at {tuple(total.shape[1:])}: "
                    "a mean image needs frames of one size",
                )
            total += x.sum(0)
            total_sq += (x * x).sum(dim=(0, 2, 3))
            count += x.shape[0]
    assert total is not None  # sequences are never empty
    return total, total_sq, count


def compute_statistics(
    sequences: Iterable[Sequence],
    *,
    size: int | None = 256,
    cache_dir: str | Path | None = None,
    frames: FrameStore | None = None,
) -> ImageStatistics:
    """Mean image and channel mean/std of every frame of ``sequences`` (the training split).

    ``size`` is the shorter side after resizing (None: as on disk). With ``cache_dir`` the
    result is read from, or written to, ``cache_dir/image_stats-<key>.npz``. ``frames``: read
    the frames from the frame cache (at ``size``) instead of decoding the images.
    """
    sequences = list(sequences)
    if not sequences:
        raise ValueError("sequences: need at least one sequence")
    key = _key(sequences, size, frames is not None)
    path = Path(cache_dir) / f"image_stats-{key[:16]}.npz" if cache_dir is not None else None
    if path is not None:
        cached = _load(path, key)
        if cached is not None:
            return cached
    if frames is not None:
        total, total_sq, count = _cached_sums(sequences, frames)
    else:
        total, total_sq, count = _decoded_sums(sequences, size)
    pixels = count * total.shape[1] * total.shape[2]
    mean_image = total / count
    channel_mean = total.sum(dim=(1, 2)) / pixels
    channel_var = (total_sq / pixels - channel_mean**2).clamp(min=0)
    stats = ImageStatistics(
        mean_image.to(torch.float32),
        channel_mean.to(torch.float32),
        channel_var.sqrt().clamp(min=1e-6).to(torch.float32),
        size,
        count,
        key,
    )
    if path is not None:
        try:
            _save(path, stats)
        except OSError as err:  # a read-only dataset still trains; the numbers are in memory
            warnings.warn(f"{path}: could not cache image statistics ({err})", stacklevel=2)
    return stats


def _decoded_sums(
    sequences: list[Sequence], size: int | None
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """As :func:`_cached_sums`, decoding and resizing each image."""
    total: torch.Tensor | None = None
    total_sq = torch.zeros(3, dtype=torch.float64)
    first: Path | None = None
    frames = 0
    for seq in sequences:
        for image_path in seq.image_paths:
            x = torch.from_numpy(read_image(image_path)).permute(2, 0, 1)[None].to(torch.float32)
            x = x / 255.0
            if size is not None:
                x = resize_short_side(x, size)
            x = x[0].to(torch.float64)
            if total is None:
                total, first = torch.zeros_like(x), image_path
            elif x.shape != total.shape:
                raise DatasetError(
                    image_path,
                    f"resized to {tuple(x.shape[1:])} but {first} to {tuple(total.shape[1:])}: "
                    "a mean image needs images of one size",
                )
            total += x
            total_sq += (x * x).sum(dim=(1, 2))
            frames += 1
    assert total is not None  # sequences are never empty
    return total, total_sq, frames
