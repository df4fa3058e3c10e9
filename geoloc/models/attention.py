"""Content augmentation: spatio-temporal soft attention over the clip's hidden states, eq. (2).

``X'_t = sum_i A^T(X_t, H_i) (A^S(X_t^j, H_i^j) H_i^j)_j`` for each frame ``t`` of the clip,
where ``X_t`` is the frame's raw trunk feature and ``H_1..H_M`` are the ``M = N - 1`` hidden
states of the VO ConvLSTM (one per consecutive pair). Every frame attends to all ``M`` states.

Conventions:

- ``A^S(X_t^j, H_i^j)``: cosine similarity of channel ``j`` of the two maps, each flattened
  over ``h x w``. The eq.'s ``sum_j`` is read as re-scaling each channel (the result has
  ``C`` channels, ``X'_t in R^{H x W x C}``), not as a sum that would collapse them.
  ``spatial_norm="cosine"`` (default) uses the cosines as they are, in ``[-1, 1]``;
  ``"softmax"`` uses ``C * softmax_j`` (positive, mean one over the channels).
- ``A^T(X_t, H_i)``: cosine similarity of the whole maps (flattened over ``C x h x w``).
  ``temporal_norm="softmax"`` (default) uses ``softmax_i(cos / temperature)``: a frame's
  temporal weights are positive and sum to one. ``"cosine"`` uses ``cos_i / sum_i |cos_i|``:
  signed, absolute values summing to one.
- Cosines divide by ``max(|a|, eps) max(|b|, eps)`` (``eps = 1e-8``), so an all-zero map
  (a dead ReLU channel) gives similarity 0 and finite gradients, not NaN.
- It computes in float32 even under bf16/fp16 autocast (half-precision inputs are cast up):
  sums of squares over a whole map overflow float16 and ``eps**2`` underflows it.

Which class to use: :class:`ContentAugmentation`.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from geoloc.models.heads import full_precision
from geoloc.models.output import AttentionWeights

__all__ = ["ContentAugmentation", "SpatialNorm", "TemporalNorm"]

TemporalNorm = Literal["softmax", "cosine"]
SpatialNorm = Literal["cosine", "softmax"]
_EPS = 1e-8


def _norm(squared: torch.Tensor) -> torch.Tensor:
    return squared.clamp_min(_EPS * _EPS).sqrt()


class ContentAugmentation(nn.Module):
    """Parameter-free attention module; ``forward(raw, memory) -> (augmented, weights)``."""

    def __init__(
        self,
        temporal_norm: TemporalNorm = "softmax",
        spatial_norm: SpatialNorm = "cosine",
        temperature: float = 1.0,
    ) -> None:
        super().__init__()
        if temporal_norm not in ("softmax", "cosine"):
            raise ValueError(
                f"temporal_norm: expected 'softmax' or 'cosine', got {temporal_norm!r}"
            )
        if spatial_norm not in ("cosine", "softmax"):
            raise ValueError(f"spatial_norm: expected 'cosine' or 'softmax', got {spatial_norm!r}")
        if not temperature > 0:
            raise ValueError(f"temperature: expected a positive number, got {temperature!r}")
        self.temporal_norm = temporal_norm
        self.spatial_norm = spatial_norm
        self.temperature = float(temperature)

    def forward(
        self, raw: torch.Tensor, memory: torch.Tensor
    ) -> tuple[torch.Tensor, AttentionWeights]:
        """``raw`` ``(B, N, C, h, w)``, ``memory`` ``(B, M, C, h, w)`` -> ``(B, N, C, h, w)``."""
        if raw.dim() != 5 or memory.dim() != 5 or raw.shape[0] != memory.shape[0]:
            raise ValueError(
                f"raw (B, N, C, h, w) and memory (B, M, C, h, w) expected, got "
                f"{tuple(raw.shape)} and {tuple(memory.shape)}"
            )
        if raw.shape[2:] != memory.shape[2:]:
            raise ValueError(
                f"raw and memory maps differ: {tuple(raw.shape[2:])} vs {tuple(memory.shape[2:])}"
            )
        with torch.autocast(raw.device.type, enabled=False):
            return self._attend(full_precision(raw), full_precision(memory))

    def _attend(
        self, raw: torch.Tensor, memory: torch.Tensor
    ) -> tuple[torch.Tensor, AttentionWeights]:
        # contiguous first: on channels_last features the batched product below falls back to
        # one small copy and product per channel (measured over 1 s instead of 0.2 ms on CPU)
        x = raw.contiguous().flatten(3)  # (B, N, C, S)
        hs = memory.contiguous().flatten(3)  # (B, M, C, S)
        dot = torch.einsum("bncs,bmcs->bnmc", x, hs)
        x_sq = x.square().sum(-1)  # (B, N, C)
        h_sq = hs.square().sum(-1)  # (B, M, C)
        # norms clamped before the square root: finite gradients for all-zero (ReLU) channels
        x_norm, h_norm = _norm(x_sq), _norm(h_sq)
        spatial = dot / (x_norm[:, :, None] * h_norm[:, None])
        x_map, h_map = _norm(x_sq.sum(-1)), _norm(h_sq.sum(-1))
        temporal = dot.sum(-1) / (x_map[:, :, None] * h_map[:, None])  # (B, N, M)
        if self.temporal_norm == "softmax":
            temporal = torch.softmax(temporal / self.temperature, dim=-1)
        else:
            temporal = temporal / temporal.abs().sum(-1, keepdim=True).clamp_min(_EPS)
        if self.spatial_norm == "softmax":
            spatial = spatial.shape[-1] * torch.softmax(spatial, dim=-1)
        weights = temporal[..., None] * spatial  # (B, N, M, C)
        # one batched product over (b, c) on contiguous operands: einsum would hand it strided
        # operands (tens of ms at B=1 on CPU), a loop over the states costs 2 ops per state
        per_channel = torch.matmul(
            weights.permute(0, 3, 1, 2).contiguous(),  # (B, C, N, M)
            hs.transpose(1, 2).contiguous(),  # (B, C, M, S)
        )
        augmented = per_channel.transpose(1, 2).reshape(raw.shape)
        return augmented, AttentionWeights(temporal=temporal, spatial=spatial)

    def extra_repr(self) -> str:
        return (
            f"temporal_norm={self.temporal_norm!r}, spatial_norm={self.spatial_norm!r}, "
            f"temperature={self.temperature}"
        )
