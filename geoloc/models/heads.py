"""Pose regression heads and the global-pose estimator's convolutions.

Conventions: a head maps a pooled feature ``(..., C)`` to ``[t, log q]`` ``(..., 6)`` through
``FC hidden -> ReLU -> dropout -> (FC 3 translation, FC 3 log quaternion)``, the paper's
"three FC layers (2048, 3 and 3)". A head computes in float32 even under bf16/fp16 autocast
(its input is cast up), so poses never pass through half precision. The estimator's convolutions are two 3x3 conv-BN-ReLU
layers at stride 1; global average pooling is done by :func:`global_pool`.

Which to use: :class:`PoseHead` (VO, global and PoseNet heads), :class:`EstimatorConvs`,
:func:`global_pool`; :func:`full_precision` to cast a half-precision tensor up.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["EstimatorConvs", "PoseHead", "full_precision", "global_pool"]


def full_precision(x: torch.Tensor) -> torch.Tensor:
    """``x`` as float32 if it is bfloat16 or float16 (what autocast produces), else unchanged."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def global_pool(x: torch.Tensor) -> torch.Tensor:
    """Average over the last two (spatial) dimensions."""
    return x.mean(dim=(-2, -1))


class PoseHead(nn.Module):
    """``FC hidden -> ReLU -> dropout -> [FC 3 (t), FC 3 (log q)]``."""

    def __init__(self, in_features: int, hidden: int = 2048, dropout: float = 0.0) -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout: expected a probability in [0, 1), got {dropout!r}")
        self.fc = nn.Linear(in_features, hidden)
        self.relu = nn.ReLU(inplace=True)
        self.dropout = nn.Dropout(dropout)
        self.fc_translation = nn.Linear(hidden, 3)
        self.fc_rotation = nn.Linear(hidden, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            z = self.dropout(self.relu(self.fc(full_precision(x))))
            return torch.cat([self.fc_translation(z), self.fc_rotation(z)], dim=-1)


class EstimatorConvs(nn.Sequential):
    """Two 3x3 conv-BN-ReLU layers ``in_channels -> channels -> channels``."""

    def __init__(self, in_channels: int, channels: int) -> None:
        super().__init__(
            nn.Conv2d(in_channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )
