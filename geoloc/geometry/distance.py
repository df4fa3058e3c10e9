"""The paper's pose distance ``D`` (eq. 7), with learnable weights (Kendall et al. 2017).

``D(P_hat, P) = |t_hat - t|_1 e^-beta + beta + |w_hat - w|_1 e^-gamma + gamma``, with
``w = log q`` from :func:`geoloc.geometry.pose_to_logq` (hemisphere ``w >= 0``). ``beta``
and ``gamma`` are learnt (``learnable=True``): the ``+ beta`` and ``+ gamma`` terms keep the
weights from growing without bound. Each loss of the model owns one ``PoseDistance``.

Per sample (heteroscedastic, :func:`heteroscedastic_distance`): the same ``D`` with ``beta`` and
``gamma`` replaced by log-scales ``s_t``, ``s_r`` predicted for each pose. ``r e^-s + s`` is the
negative log-likelihood of ``r >= 0`` under an exponential distribution of mean ``e^s`` (the
distribution of ``|x|`` for a Laplace ``x`` of scale ``e^s``), so ``e^{s_t}`` estimates
``|t_hat - t|_1`` and ``e^{s_r}`` estimates ``|w_hat - w|_1`` of that sample.
"""

from __future__ import annotations

from typing import Literal

import pypose as pp
import torch
from torch import nn

from geoloc.geometry._validate import check_last_dims, check_same_batch
from geoloc.geometry.logq import pose_to_logq

Reduction = Literal["mean", "sum", "none"]

__all__ = ["PoseDistance", "heteroscedastic_distance"]


class PoseDistance(nn.Module):
    """``D`` between two SE3 batches of the same shape.

    Args:
        beta: initial translation weight; the default -3 is the paper's (MapNet starts at 0).
        gamma: initial rotation weight; the default 0 is the paper's (MapNet starts at -3).
        learnable: make ``beta`` and ``gamma`` parameters; otherwise they are fixed buffers.
        reduction: ``"mean"`` or ``"sum"`` over the batch, or ``"none"`` for the batch shape.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import PoseDistance, logq_to_pose
        >>> D = PoseDistance(beta=0.0, gamma=0.0)
        >>> pred = logq_to_pose(torch.tensor([[0.1, 0.2, 0.0, 0.0, 0.0, 0.05]]))
        >>> gt = logq_to_pose(torch.zeros(1, 6))
        >>> round(D(pred, gt).item(), 6)  # |dt|_1 e^0 + 0 + |dw|_1 e^0 + 0
        0.35
    """

    def __init__(
        self,
        beta: float = -3.0,
        gamma: float = 0.0,
        learnable: bool = True,
        reduction: Reduction = "mean",
    ) -> None:
        super().__init__()
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction: expected 'mean', 'sum' or 'none', got {reduction!r}")
        self.reduction = reduction
        b = torch.tensor(float(beta))
        g = torch.tensor(float(gamma))
        if learnable:
            self.beta = nn.Parameter(b)
            self.gamma = nn.Parameter(g)
        else:
            self.register_buffer("beta", b)
            self.register_buffer("gamma", g)

    def forward(self, P_hat: pp.LieTensor, P: pp.LieTensor) -> torch.Tensor:
        """``D(P_hat, P)``, reduced as configured."""
        return self.logq_distance(pose_to_logq(P_hat), pose_to_logq(P))

    def logq_distance(self, v_hat: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """``D`` on ``(..., 6)`` vectors ``[t, log q]`` directly."""
        check_last_dims(v_hat, (6,), "v_hat")
        check_last_dims(v, (6,), "v")
        check_same_batch(v_hat, v, "v_hat", "v")
        dt = (v_hat[..., :3] - v[..., :3]).abs().sum(-1)
        dw = (v_hat[..., 3:] - v[..., 3:]).abs().sum(-1)
        if self.reduction == "mean":
            dt, dw = dt.mean(), dw.mean()
        elif self.reduction == "sum":
            n = dt.numel()
            return (
                dt.sum() * torch.exp(-self.beta)
                + dw.sum() * torch.exp(-self.gamma)
                + n * (self.beta + self.gamma)
            )
        return dt * torch.exp(-self.beta) + self.beta + dw * torch.exp(-self.gamma) + self.gamma

    def extra_repr(self) -> str:
        return f"beta={float(self.beta):.4g}, gamma={float(self.gamma):.4g}, reduction={self.reduction!r}"


def heteroscedastic_distance(
    v_hat: torch.Tensor, v: torch.Tensor, log_scale: torch.Tensor
) -> torch.Tensor:
    """``|t_hat - t|_1 e^-s_t + s_t + |w_hat - w|_1 e^-s_r + s_r`` per sample, unreduced.

    ``v_hat``, ``v``: ``(..., 6)`` vectors ``[t, log q]``; ``log_scale``: ``(..., 2)``
    ``[s_t, s_r]`` of each ``v_hat``. With the same ``(beta, gamma)`` for every sample it is
    :meth:`PoseDistance.logq_distance`.
    """
    check_last_dims(v_hat, (6,), "v_hat")
    check_last_dims(v, (6,), "v")
    check_last_dims(log_scale, (2,), "log_scale")
    check_same_batch(v_hat, v, "v_hat", "v")
    check_same_batch(v_hat[..., :2], log_scale, "v_hat", "log_scale")
    dt = (v_hat[..., :3] - v[..., :3]).abs().sum(-1)
    dw = (v_hat[..., 3:] - v[..., 3:]).abs().sum(-1)
    s_t, s_r = log_scale[..., 0], log_scale[..., 1]
    return dt * torch.exp(-s_t) + s_t + dw * torch.exp(-s_r) + s_r
