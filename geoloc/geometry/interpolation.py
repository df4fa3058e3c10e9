"""Poses at query times between timestamped poses: linear translation, slerp rotation.

Conventions: ``stamps`` strictly increasing (any real or integer unit, e.g. RobotCar's
microseconds); each query ``s`` with ``stamps[i] <= s <= stamps[i+1]`` gets
``t = (1 - tau) t_i + tau t_{i+1}`` and ``q = slerp(q_i, q_{i+1}, tau)`` along the shorter
arc, ``tau = (s - stamps[i]) / (stamps[i+1] - stamps[i])``. A query equal to a stamp returns
that pose (up to rounding and the sign of q). Queries outside ``[stamps[0], stamps[-1]]`` are an error (no
extrapolation). Fractions are computed in float64 from integer differences, so
microsecond stamps of order 1e15 keep full precision.

Which function to use:

- poses at image timestamps from a pose stream (RobotCar INS): :func:`interpolate_poses`
- where each query falls (the bracketing interval and its length): :func:`bracket`
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import pose_data
from geoloc.geometry.quaternion import quaternion_normalize, quaternion_slerp

__all__ = ["bracket", "interpolate_poses"]


def bracket(
    stamps: torch.Tensor, query: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(lower, tau, gap)`` for each query: ``stamps[lower] <= q <= stamps[lower + 1]``.

    ``tau`` in ``[0, 1]`` (float64) is the fraction of the way from ``lower`` to ``lower + 1``
    and ``gap = stamps[lower + 1] - stamps[lower]`` (in the stamps' dtype). Raises
    ``ValueError`` for fewer than two stamps, stamps not strictly increasing, or a query
    outside ``[stamps[0], stamps[-1]]``.
    """
    if stamps.dim() != 1 or query.dim() != 1:
        raise ValueError(
            f"stamps and query must be 1-D, got shapes {tuple(stamps.shape)} and {tuple(query.shape)}"
        )
    if stamps.numel() < 2:
        raise ValueError(f"stamps: need at least 2 timestamps to interpolate, got {stamps.numel()}")
    steps = stamps[1:] - stamps[:-1]
    if bool((steps <= 0).any()):
        i = int(torch.nonzero(steps <= 0)[0])
        raise ValueError(
            f"stamps: must be strictly increasing, but stamps[{i}] = {stamps[i].item()} and "
            f"stamps[{i + 1}] = {stamps[i + 1].item()}"
        )
    query = query.to(stamps.dtype)
    outside = (query < stamps[0]) | (query > stamps[-1])
    if bool(outside.any()):
        i = int(torch.nonzero(outside)[0])
        raise ValueError(
            f"query: {int(outside.sum())} of {query.numel()} queries lie outside "
            f"[{stamps[0].item()}, {stamps[-1].item()}] (first: query[{i}] = {query[i].item()})"
        )
    lower = torch.searchsorted(stamps, query, right=True) - 1
    lower = lower.clamp(max=stamps.numel() - 2)
    gap = stamps[lower + 1] - stamps[lower]
    tau = (query - stamps[lower]).to(torch.float64) / gap.to(torch.float64)
    return lower, tau, gap


def interpolate_poses(
    stamps: torch.Tensor, poses: pp.LieTensor, query: torch.Tensor
) -> pp.LieTensor:
    """SE3 poses ``(M,)`` at ``query`` times from poses ``(K,)`` at ``stamps`` (see module doc).

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import interpolate_poses, logq_to_pose, pose_to_logq
        >>> poses = logq_to_pose(torch.tensor([[0.0, 0, 0, 0, 0, 0], [2, 0, 0, 0, 0, math.pi / 4]]))
        >>> mid = interpolate_poses(torch.tensor([0.0, 1.0]), poses, torch.tensor([0.5]))
        >>> (pose_to_logq(mid) / torch.tensor([1, 1, 1, 1, 1, math.pi])).round(decimals=6)
        tensor([[1.0000, 0.0000, 0.0000, 0.0000, 0.0000, 0.1250]])
    """
    x = pose_data(poses, "poses")
    if x.dim() != 2 or x.shape[0] != stamps.shape[0]:
        raise ValueError(
            f"poses: expected batch shape ({stamps.shape[0]},) to match stamps, "
            f"got {tuple(x.shape[:-1])}"
        )
    lower, tau, _ = bracket(stamps, query)
    tau = tau.to(x.dtype)
    a, b = x[lower], x[lower + 1]
    t = a[:, :3] + tau[:, None] * (b[:, :3] - a[:, :3])
    q = quaternion_normalize(quaternion_slerp(a[:, 3:], b[:, 3:], tau))
    return pp.SE3(torch.cat([t, q], dim=-1))
