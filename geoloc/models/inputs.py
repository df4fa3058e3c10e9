"""Checks on the clips given to a model: ``(B, N, 3, H, W)`` floats, ``H, W`` multiples of 32."""

from __future__ import annotations

import torch

__all__ = ["STRIDE", "check_clip"]

#: total stride of the ResNet trunk; input sizes must be multiples of it
STRIDE = 32


def _nearest_sizes(n: int) -> str:
    down, up = (n // STRIDE) * STRIDE, -(-n // STRIDE) * STRIDE
    return f"{up}" if down == 0 else f"{down} or {up}"


def check_clip(clip: torch.Tensor, min_frames: int = 1) -> tuple[int, int]:
    """``(B, N)`` of a valid clip, else ``ValueError`` naming what is wrong."""
    if not isinstance(clip, torch.Tensor):
        raise ValueError(f"clip: expected a torch.Tensor, got {type(clip).__name__}")
    if clip.dim() != 5 or clip.shape[2] != 3:
        raise ValueError(f"clip: expected shape (B, N, 3, H, W), got {tuple(clip.shape)}")
    if not clip.is_floating_point():
        raise ValueError(f"clip: expected a floating-point tensor, got {clip.dtype}")
    B, N, _, H, W = clip.shape
    if B < 1 or N < min_frames:
        raise ValueError(
            f"clip: expected at least 1 clip of at least {min_frames} frames, got B={B}, N={N}"
        )
    for name, n in (("height", H), ("width", W)):
        if n < STRIDE or n % STRIDE:
            raise ValueError(
                f"clip: image size {H}x{W} (HxW): the {name} {n} is not a positive multiple of "
                f"{STRIDE}, the trunk's stride; pad or crop it to {_nearest_sizes(n)}"
            )
    return B, N
