"""The records every model returns.

Conventions: poses are pypose SE3 ``(B, N)`` camera-to-world made from the raw ``[t, log q]``
head outputs by :func:`geoloc.geometry.logq_to_pose`; relative poses are
``T_{i,i+1} = P_i^-1 P_{i+1}`` (in camera ``i``'s frame), ``(B, N-1)``. A model built with
``uncertainty=True`` also returns the log-scales ``[s_t, s_r]`` of each pose
(``global_log_scale`` ``(B, N, 2)``, ``relative_log_scale`` ``(B, N-1, 2)``), in the units of
the loss: ``e^{s_t}`` is the expected ``|t_hat - t|_1`` of the (normalized) translation,
``e^{s_r}`` the expected ``|w_hat - w|_1`` of the log quaternion.
"""

from __future__ import annotations

from dataclasses import dataclass

import pypose as pp
import torch

from geoloc.geometry import logq_to_pose
from geoloc.models.heads import full_precision, split_log_scales

__all__ = ["AttentionWeights", "PoseOutput", "make_output"]


@dataclass(frozen=True)
class AttentionWeights:
    """Content-augmentation weights for ``N`` frames over ``M = N - 1`` hidden states.

    ``temporal`` ``(B, N, M)``: ``A^T(X_t, H_i)`` after normalization (see
    :class:`geoloc.models.attention.ContentAugmentation`); ``spatial`` ``(B, N, M, C)``:
    ``A^S(X_t^j, H_i^j)`` per channel ``j``.
    """

    temporal: torch.Tensor
    spatial: torch.Tensor


@dataclass(frozen=True)
class PoseOutput:
    """What ``model(clip)`` returns; ``relative_*`` are ``None`` for PoseNet and MapNet."""

    global_poses: pp.LieTensor
    global_logq: torch.Tensor
    relative_poses: pp.LieTensor | None = None
    relative_logq: torch.Tensor | None = None
    attention: AttentionWeights | None = None
    global_log_scale: torch.Tensor | None = None
    relative_log_scale: torch.Tensor | None = None


def make_output(
    global_logq: torch.Tensor,
    relative_logq: torch.Tensor | None = None,
    attention: AttentionWeights | None = None,
) -> PoseOutput:
    """Wrap raw ``(B, N, 6)`` / ``(B, N-1, 6)`` head outputs as poses (half precision -> float32);
    outputs of 8 values carry the log-scales in their last two."""
    global_logq, global_scale = split_log_scales(full_precision(global_logq))
    relative_scale = None
    if relative_logq is not None:
        relative_logq, relative_scale = split_log_scales(full_precision(relative_logq))
    # Pose algebra never runs under autocast (its products would be cast to half precision).
    with torch.autocast(global_logq.device.type, enabled=False):
        return PoseOutput(
            global_poses=logq_to_pose(global_logq),
            global_logq=global_logq,
            relative_poses=None if relative_logq is None else logq_to_pose(relative_logq),
            relative_logq=relative_logq,
            attention=attention,
            global_log_scale=global_scale,
            relative_log_scale=relative_scale,
        )
