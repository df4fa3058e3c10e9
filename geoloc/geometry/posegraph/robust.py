"""Robust kernels on the prior terms of :class:`~geoloc.geometry.PoseGraph` (Huber, Cauchy).

A kernel down-weights a prior by a weight function ``omega`` of its distance ``x``: the
robust term's gradient is ``omega(x)`` times the plain term's, with scale ``k``:

- ``"huber"``:  ``omega(x) = min(1, k / x)``;
- ``"cauchy"``: ``omega(x) = 1 / (1 + (x / k)^2)``.

The distance is the prior's residual after weighting: ``"se3"``: ``x = |r|_W =
sqrt(sum_j w_j r_j^2)`` (the whitened norm, GTSAM's Mahalanobis distance), whose plain term
``x^2 / 2`` becomes exactly GTSAM's ``mEstimator.Huber`` / ``Cauchy`` loss of a
``noiseModel.Robust``: ``x^2 / 2`` up to ``k`` then ``k x - k^2 / 2``, and
``k^2 / 2 log(1 + x^2 / k^2)``. ``"paper"``: ``x = d = sum_j w_j kappa(r_j)``, the paper's
distance ``D(P_i, P'_i)`` (weighted, Charbonnier-smoothed L1), whose plain term ``d`` is
already linear; the same weights make it ``d`` up to ``k`` then ``k (1 + log(d / k))``
(Huber), and ``k atan(d / k)`` (Cauchy).

Both kernels make ``rho(x)`` concave in the plain term (``x^2`` for ``"se3"``, ``d`` for
``"paper"``), so the reweighted plain term, ``omega`` frozen at the current estimate,
majorizes the robust one: the solver linearizes with the plain term's curvature times
``omega`` (IRLS), which is GTSAM's treatment of robust factors too.

Which function to use: :func:`prior_kernel` (cost and weight of each prior), with the
kernel's name checked by :func:`check_robust`.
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
    """Robust cost and weight ``omega`` of each prior from its plain term (both ``plain.shape``).

    ``plain``: ``"se3"``: the squared whitened norm ``x^2 = sum_j w_j r_j^2`` (twice the
    plain cost); ``"paper"``: the distance ``d`` (the plain cost).
    """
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
