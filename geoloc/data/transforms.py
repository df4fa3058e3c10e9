"""Clip transforms (kornia): resize, colour jitter, normalization, crop to a multiple of 32.

A transform maps one clip's ``uint8 (N, 3, H, W)`` RGB images to ``float32 (N, 3, H', W')``
in this order:

1. scale to ``[0, 1]``; resize so the shorter side is ``size`` (bilinear, antialiased;
   the longer side is truncated, 640x480 -> 341x256);
2. colour jitter (outdoor training), one draw for the whole clip;
3. normalize: subtract the pixel-wise mean image (``"mean_image"``, the paper), or
   ``(x - mean) / std`` per channel (``"channel"``, MapNet), or nothing (``"none"``);
4. crop to the largest height and width that are multiples of ``multiple`` (32: the
   backbone's stride), centred (``crop="center"``, evaluation) or at a random offset
   (``crop="random"``, training); ``crop="none"`` keeps the resized size.

Every geometric choice (the crop offset) is drawn once per clip, so all frames of a clip
get the same transform. The mean image is subtracted before cropping, so it is cropped with
the frames. Random draws use torch's global generator (DataLoader seeds it per worker).

:class:`BatchTransform` applies the same transform to a whole batch of clips
``(B, N, 3, H, W)`` on the tensor's device (the GPU in training, fed by the frame cache):
the same steps in the same order, one draw of crop offset and jitter per clip, the
parameters drawn from torch's global CPU generator (so a checkpoint's RNG state covers them)
and applied on the device in one pass.

Which function to use: :func:`make_transform`; :class:`BatchTransform` of it for batches.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import kornia.augmentation as KA
import torch
from kornia.geometry.transform import resize

if TYPE_CHECKING:
    from geoloc.data.statistics import ImageStatistics

__all__ = ["BatchTransform", "ClipTransform", "make_transform", "resize_short_side"]

Normalization = Literal["mean_image", "channel", "none"]
Crop = Literal["center", "random", "none"]


def resize_short_side(x: torch.Tensor, size: int) -> torch.Tensor:
    """Resize ``(B, 3, H, W)`` float images so the shorter side is ``size`` (no-op if it is)."""
    if min(x.shape[-2:]) == size:
        return x
    return resize(x, size, interpolation="bilinear", side="short", antialias=True)


class ClipTransform:
    """A callable clip transform; build it with :func:`make_transform`."""

    def __init__(
        self,
        size: int | None,
        normalization: Normalization,
        statistics: ImageStatistics | None,
        crop: Crop,
        multiple: int,
        color_jitter: tuple[float, float, float, float] | None,
    ) -> None:
        self.size, self.normalization, self.statistics = size, normalization, statistics
        self.crop, self.multiple = crop, multiple
        self.jitter = (
            KA.ColorJitter(*color_jitter, same_on_batch=True, p=1.0) if color_jitter else None
        )
        # A batch of clips draws per clip, never the same for all (BatchTransform).
        self._batch_jitter = (
            KA.ColorJitter(*color_jitter, same_on_batch=False, p=1.0) if color_jitter else None
        )

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected (N, 3, H, W), got {tuple(images.shape)}")
        x = images.to(torch.float32)
        if images.dtype == torch.uint8:
            x = x / 255.0
        if self.size is not None:
            x = resize_short_side(x, self.size)
        if self.jitter is not None:
            x = self.jitter(x).clamp(0.0, 1.0)
        x = self._normalize(x)
        return self._crop(x)

    def _normalize(self, x: torch.Tensor) -> torch.Tensor:
        if self.normalization == "none":
            return x
        stats = self.statistics
        assert stats is not None  # checked by make_transform
        if self.normalization == "channel":
            mean = stats.channel_mean.to(x)[None, :, None, None]
            std = stats.channel_std.to(x)[None, :, None, None]
            return (x - mean) / std
        if stats.mean_image.shape != x.shape[1:]:
            raise ValueError(
                f"statistics: mean image is {tuple(stats.mean_image.shape)} but the resized "
                f"frames are {tuple(x.shape[1:])}; compute the statistics at the same size"
            )
        return x - stats.mean_image.to(x)[None]

    def crop_size(self, h: int, w: int) -> tuple[int, int]:
        """The cropped ``(height, width)`` of ``h x w`` frames: multiples of ``multiple``."""
        if self.crop == "none":
            return h, w
        ch, cw = (h // self.multiple) * self.multiple, (w // self.multiple) * self.multiple
        if ch == 0 or cw == 0:
            raise ValueError(f"images of {h}x{w} are smaller than multiple={self.multiple}")
        return ch, cw

    def crop_offset(self, h: int, w: int) -> tuple[int, int]:
        """``(top, left)`` of one clip's crop (drawn for ``crop="random"``)."""
        ch, cw = self.crop_size(h, w)
        if self.crop != "random":
            return (h - ch) // 2, (w - cw) // 2
        top = int(torch.randint(0, h - ch + 1, ()).item())
        left = int(torch.randint(0, w - cw + 1, ()).item())
        return top, left

    def _crop(self, x: torch.Tensor) -> torch.Tensor:
        if self.crop == "none":
            return x
        h, w = x.shape[-2:]
        (ch, cw), (top, left) = self.crop_size(h, w), self.crop_offset(h, w)
        return x[..., top : top + ch, left : left + cw].contiguous()


class BatchTransform:
    """A :class:`ClipTransform` over batches of clips ``(B, N, 3, H, W)`` on their device."""

    def __init__(self, clip: ClipTransform) -> None:
        self.clip = clip

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images: expected (B, N, 3, H, W), got {tuple(images.shape)}")
        t = self.clip
        B, N = images.shape[:2]
        x = images.flatten(0, 1).to(torch.float32)
        if images.dtype == torch.uint8:
            x = x / 255.0
        if t.size is not None:
            x = resize_short_side(x, t.size)
        if t.jitter is not None:
            x = self._jitter(x, B, N)
        x = t._normalize(x)
        h, w = x.shape[-2:]
        ch, cw = t.crop_size(h, w)
        x = x.unflatten(0, (B, N))
        if (ch, cw) == (h, w):
            return x.contiguous()
        offsets = [t.crop_offset(h, w) for _ in range(B)]
        return torch.stack([x[b, :, :, i : i + ch, j : j + cw] for b, (i, j) in enumerate(offsets)])

    def _jitter(self, x: torch.Tensor, clips: int, frames: int) -> torch.Tensor:
        """Colour jitter drawn per clip (on the CPU generator), shared by the clip's frames."""
        jitter = self.clip._batch_jitter
        assert jitter is not None
        params = jitter.forward_parameters(torch.Size((clips, *x.shape[1:])))
        per_frame = {
            k: (v.repeat_interleave(frames) if k.endswith("_factor") or k == "batch_prob" else v)
            for k, v in params.items()
        }
        per_frame["forward_input_shape"] = torch.tensor(x.shape)
        per_frame = {k: v.to(x.device) for k, v in per_frame.items()}
        return jitter(x, params=per_frame).clamp(0.0, 1.0)


def make_transform(
    *,
    size: int | None = 256,
    normalization: Normalization = "mean_image",
    statistics: ImageStatistics | None = None,
    crop: Crop = "center",
    multiple: int = 32,
    color_jitter: tuple[float, float, float, float] | None = None,
) -> ClipTransform:
    """A clip transform (see the module doc).

    ``statistics`` (from :func:`geoloc.data.compute_statistics` at the same ``size``) is
    required unless ``normalization="none"``. ``color_jitter = (brightness, contrast,
    saturation, hue)``, e.g. MapNet's outdoor ``(0.7, 0.7, 0.7, 0.5)``.
    """
    if normalization not in ("mean_image", "channel", "none"):
        raise ValueError(
            f"normalization: expected 'mean_image', 'channel' or 'none', got {normalization!r}"
        )
    if crop not in ("center", "random", "none"):
        raise ValueError(f"crop: expected 'center', 'random' or 'none', got {crop!r}")
    if normalization != "none" and statistics is None:
        raise ValueError(f"statistics: required for normalization={normalization!r}")
    if size is not None and size < 1:
        raise ValueError(f"size: must be positive, got {size}")
    if multiple < 1:
        raise ValueError(f"multiple: must be positive, got {multiple}")
    if statistics is not None and statistics.size != size:
        raise ValueError(
            f"statistics: computed at size {statistics.size}, the transform resizes to {size}"
        )
    if color_jitter is not None and len(color_jitter) != 4:
        raise ValueError(f"color_jitter: expected 4 numbers, got {color_jitter!r}")
    return ClipTransform(size, normalization, statistics, crop, multiple, color_jitter)
