"""Robust kernels on the prior terms of :class:`~geoloc.geometry.PoseGraph` (Huber, Cauchy).

A kernel of scale ``k`` scales the gradient of a prior's plain term by a weight ``omega(x)``
of its weighted distance ``x`` (docs/posegraph.md, "Weights and robust priors", has the
formulas); the solver linearizes with ``omega`` times the plain curvature (IRLS).

Which function to use: :func:`check_robust` for the arguments, :func:`prior_kernel` for the
cost and weight of each prior.
"""

from __future__ import annotations

import math

import torch

__all__ = ["KERNEL_CODES", "ROBUST_KERNELS", "check_robust", "prior_kernel"]

ROBUST_KERNELS = ("huber", "cauchy")
KERNEL_CODES = {None: 0, "huber": 1, "cauchy": 2}  # the fused kernel's codes


def check_robust(robust: str | None, scale: float | None) -> tuple[str, float] | None:
    """``(kind, k)`` for :func:`prior_kernel`, ``None`` without a kernel; ``ValueError`` else."""
    if robust is None:
        if scale is not None:
            raise ValueError(
                f"robust_scale: given ({scale!r}) without a kernel; pass robust='huber' or "
                "'cauchy' as well"
            )
        return None
    if robust not in ROBUST_KERNELS:
        raise ValueError(f"robust: expected None or one of {ROBUST_KERNELS}, got {robust!r}")
    if scale is None:
        raise ValueError(
            f"robust_scale: required with robust={robust!r}: the weighted prior distance "
            "beyond which a prior is down-weighted (see docs/posegraph.md)"
        )
    try:
        k = float(scale)
    except (TypeError, ValueError):
        raise ValueError(f"robust_scale: expected a number, got {scale!r}") from None
    if not (k > 0 and math.isfinite(k)):
        raise ValueError(f"robust_scale: must be finite and > 0, got {k}")
    return robust, k


def prior_kernel(
    model: str, kind: str, k: float, plain: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Robust cost and weight ``omega`` of each prior from its plain term ``plain``: ``"se3"``:
    ``x^2 = sum_j w_j r_j^2`` (twice the plain cost); ``"paper"``: the distance ``d``."""
    if model == "se3":
        s = plain
        if kind == "huber":
            inside = s <= k * k
            x = torch.sqrt(s.clamp_min(k * k))  # only read outside, where s > k^2 > 0
            cost = torch.where(inside, 0.5 * s, k * x - 0.5 * k * k)
            return cost, torch.where(inside, torch.ones_like(s), k / x)
        ratio = s / (k * k)
        return 0.5 * k * k * torch.log1p(ratio), 1 / (1 + ratio)
    d = plain
    if kind == "huber":
        inside = d <= k
        far = d.clamp_min(k)
        cost = torch.where(inside, d, k * (1 + torch.log(far / k)))
        return cost, torch.where(inside, torch.ones_like(d), k / far)
    ratio = d / k
    return k * torch.atan(ratio), 1 / (1 + ratio * ratio)
