"""Pose regression heads and the global-pose estimator's convolutions.

Conventions: a head maps a pooled feature ``(..., C)`` to ``[t, log q]`` ``(..., 6)`` through
``FC hidden -> ReLU -> dropout -> (FC 3 translation, FC 3 log quaternion)``, the paper's
"three FC layers (2048, 3 and 3)". With ``uncertainty=True`` a third FC 2 gives the log-scales
``[s_t, s_r]`` of that pose (``(..., 8) = [t, log q, s_t, s_r]``), bounded below by
:data:`LOG_SCALE_MIN` through ``s = LOG_SCALE_MIN + softplus(a - LOG_SCALE_MIN)`` (docs/model.md,
"Per-frame uncertainty"); :meth:`PoseHead.init_log_scales` starts every ``s`` at a given value. A head computes in float32 even under bf16/fp16 autocast
(its input is cast up), so poses never pass through half precision. The estimator's convolutions are two 3x3 conv-BN-ReLU
layers at stride 1; global average pooling is done by :func:`global_pool`.

Which to use: :class:`PoseHead` (VO, global and PoseNet heads), :class:`EstimatorConvs`,
:func:`split_log_scales` to separate ``[t, log q]`` from the log-scales,
:func:`global_pool`; :func:`full_precision` to cast a half-precision tensor up.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "LOG_SCALE_MIN",
    "EstimatorConvs",
    "PoseHead",
    "full_precision",
    "global_pool",
    "split_log_scales",
]

#: The least log-scale a head predicts: ``e^-6`` (in the loss's units: normalized translation,
#: log quaternion) bounds the weight ``e^-s`` of a frame the network fits exactly.
LOG_SCALE_MIN = -6.0


def split_log_scales(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A head's output ``(..., 6)`` or ``(..., 8)`` -> ``[t, log q]`` and ``[s_t, s_r]`` (or None)."""
    if raw.shape[-1] == 8:
        return raw[..., :6], raw[..., 6:]
    if raw.shape[-1] != 6:
        raise ValueError(f"pose head output: expected 6 or 8 values, got {raw.shape[-1]}")
    return raw, None


def full_precision(x: torch.Tensor) -> torch.Tensor:
    """``x`` as float32 if it is bfloat16 or float16 (what autocast produces), else unchanged."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def global_pool(x: torch.Tensor) -> torch.Tensor:
    """Average over the last two (spatial) dimensions."""
    return x.mean(dim=(-2, -1))


class PoseHead(nn.Module):
    """``FC hidden -> ReLU -> dropout -> [FC 3 (t), FC 3 (log q)]`` (``+ FC 2 (s_t, s_r)``)."""

    def __init__(
        self,
        in_features: int,
        hidden: int = 2048,
        dropout: float = 0.0,
        uncertainty: bool = False,
    ) -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout: expected a probability in [0, 1), got {dropout!r}")
        self.fc = nn.Linear(in_features, hidden)
        self.relu = nn.ReLU(inplace=True)
        self.dropout = nn.Dropout(dropout)
        self.fc_translation = nn.Linear(hidden, 3)
        self.fc_rotation = nn.Linear(hidden, 3)
        self.fc_log_scale = nn.Linear(hidden, 2) if uncertainty else None

    def init_log_scales(self, s_t: float, s_r: float) -> None:
        """Start every predicted ``[s_t, s_r]`` at these values (zero weights, matching bias)."""
        if self.fc_log_scale is None:
            raise ValueError("init_log_scales: this head predicts no log-scales")
        values = []
        for name, s in (("s_t", s_t), ("s_r", s_r)):
            if s <= LOG_SCALE_MIN:
                raise ValueError(f"{name}: initial log-scale must be > {LOG_SCALE_MIN}, got {s}")
            values.append(LOG_SCALE_MIN + math.log(math.expm1(s - LOG_SCALE_MIN)))
        with torch.no_grad():
            self.fc_log_scale.weight.zero_()
            self.fc_log_scale.bias.copy_(torch.tensor(values))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            z = self.dropout(self.relu(self.fc(full_precision(x))))
            parts = [self.fc_translation(z), self.fc_rotation(z)]
            if self.fc_log_scale is not None:
                a = self.fc_log_scale(z)
                parts.append(LOG_SCALE_MIN + F.softplus(a - LOG_SCALE_MIN))
            return torch.cat(parts, dim=-1)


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
