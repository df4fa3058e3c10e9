"""Composing, inverting and differencing camera-to-world poses.

``compose(Pa, Pb)`` is ``Pa Pb``: apply ``Pb`` first, then ``Pa``. The relative pose from
frame ``a`` to frame ``b`` is expressed in camera ``a``'s frame,
``T_ab = Pa^-1 Pb``, so that ``Pb = Pa T_ab``; it does not change when the world frame
changes (``G Pa``, ``G Pb`` give the same ``T_ab``), which is why a VO network can predict it.
The paper writes ``P^vo_{i+1,i} P_i`` in world-to-camera notation; it is ``P_i T_{i,i+1}`` here.
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import check_last_dims, pose_data
from geoloc.geometry.lie import se3_compose, se3_inverse
from geoloc.geometry.quaternion import quaternion_rotate

__all__ = [
    "affine_translation",
    "compose",
    "consecutive_relative_poses",
    "invert",
    "relative_pose",
    "transform_points",
]


def compose(Pa: pp.LieTensor, Pb: pp.LieTensor) -> pp.LieTensor:
    """``Pa Pb`` (broadcasting over batch dimensions).

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import compose, logq_to_pose
        >>> turn = logq_to_pose(torch.tensor([0, 0, 0, 0, 0, math.pi / 4]))  # 90 deg about z
        >>> step = logq_to_pose(torch.tensor([1.0, 0, 0, 0, 0, 0]))  # 1 m along x
        >>> compose(turn, step).translation().round(decimals=6)  # the step, turned
        tensor([0., 1., 0.])
    """
    return pp.SE3(se3_compose(pose_data(Pa, "Pa"), pose_data(Pb, "Pb")))


def invert(P: pp.LieTensor) -> pp.LieTensor:
    """``P^-1``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import compose, identity_pose, invert, logq_to_pose, pose_errors
        >>> P = logq_to_pose(torch.tensor([1.0, 2, 3, 0.1, 0.2, 0.3]))
        >>> t_err, r_err = pose_errors(compose(P, invert(P)), identity_pose())
        >>> bool(t_err < 1e-6 and r_err < 1e-3)
        True
    """
    return pp.SE3(se3_inverse(pose_data(P, "P")))


def relative_pose(Pa: pp.LieTensor, Pb: pp.LieTensor) -> pp.LieTensor:
    """``Pa^-1 Pb``: the motion from ``a`` to ``b`` in ``a``'s camera frame.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import logq_to_pose, relative_pose
        >>> Pa = logq_to_pose(torch.tensor([1.0, 0, 0, 0, 0, math.pi / 4]))  # facing +y
        >>> Pb = logq_to_pose(torch.tensor([1.0, 2, 0, 0, 0, math.pi / 4]))  # 2 m further along +y
        >>> relative_pose(Pa, Pb).translation().round(decimals=6)  # 2 m along camera a's x
        tensor([2., 0., 0.])
    """
    return pp.SE3(se3_compose(se3_inverse(pose_data(Pa, "Pa")), pose_data(Pb, "Pb")))


def consecutive_relative_poses(P: pp.LieTensor) -> pp.LieTensor:
    """``T_{i,i+1} = P_i^-1 P_{i+1}`` along the last batch dimension: ``(..., N) -> (..., N-1)``.

    Examples:
        >>> import pypose as pp
        >>> from geoloc.geometry import consecutive_relative_poses
        >>> consecutive_relative_poses(pp.randn_SE3(2, 7)).shape  # two clips of seven poses
        torch.Size([2, 6, 7])
    """
    x = pose_data(P, "P")
    if x.dim() < 2 or x.shape[-2] < 2:
        raise ValueError(
            f"P: need a sequence of at least 2 poses, got batch shape {tuple(x.shape[:-1])}"
        )
    return pp.SE3(se3_compose(se3_inverse(x[..., :-1, :]), x[..., 1:, :]))


def transform_points(P: pp.LieTensor, points: torch.Tensor) -> torch.Tensor:
    """Map points ``(..., 3)`` from the camera frame to the world frame: ``R x + t``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import logq_to_pose, transform_points
        >>> P = logq_to_pose(torch.tensor([0.0, 0, 5, 0, 0, 0]))
        >>> transform_points(P, torch.tensor([[0.0, 0, 1]]))  # 1 m ahead of the camera
        tensor([[0., 0., 6.]])
    """
    x = pose_data(P, "P")
    check_last_dims(points, (3,), "points")
    return x[..., :3] + quaternion_rotate(x[..., 3:], points)


def affine_translation(
    P: pp.LieTensor, scale: torch.Tensor | float, shift: torch.Tensor | float = 0.0
) -> pp.LieTensor:
    """Poses with translation ``t * scale + shift`` (per axis) and the same rotation.

    This is how datasets normalize translations (``scale = 1 / std``, ``shift = -mean / std``)
    and undo it. Only an equal scale on all axes keeps relative poses rigid motions.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import affine_translation, logq_to_pose
        >>> P = logq_to_pose(torch.tensor([2.0, 4, 6, 0, 0, 0]))
        >>> affine_translation(P, 0.5, shift=-1.0).translation()
        tensor([0., 1., 2.])
    """
    x = pose_data(P, "P")
    scale = torch.as_tensor(scale, dtype=x.dtype, device=x.device)
    shift = torch.as_tensor(shift, dtype=x.dtype, device=x.device)
    return pp.SE3(torch.cat([x[..., :3] * scale + shift, x[..., 3:]], dim=-1))
