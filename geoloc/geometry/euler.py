"""Euler angles (roll, pitch, yaw) to rotations, in the Oxford RobotCar convention.

Conventions: angles in radians; ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (rotate about x by roll
first, then about the fixed y by pitch, then about the fixed z by yaw), which is how the
RobotCar SDK's ``euler_to_so3`` builds the rotation of an ``ins.csv`` row or a ``vo.csv``
relative pose. Each elementary rotation is right-handed: ``Rz(a) = [[c, -s, 0], [s, c, 0], [0, 0, 1]]``.

Which function to use:

- a rotation matrix from angles: :func:`euler_to_matrix`
- an SE3 pose from ``x, y, z, roll, pitch, yaw`` (INS and VO rows): :func:`pose_from_xyz_rpy`
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import check_finite, check_last_dims
from geoloc.geometry.conversions import pose_from_rotation_translation

__all__ = ["euler_to_matrix", "pose_from_xyz_rpy"]


def euler_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` angles ``[roll, pitch, yaw]`` to ``(..., 3, 3)`` rotations ``Rz Ry Rx``.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import euler_to_matrix
        >>> R = euler_to_matrix(torch.tensor([0, 0, math.pi / 2]))  # yaw 90 deg
        >>> torch.allclose(R @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]), atol=1e-7)
        True
    """
    check_last_dims(rpy, (3,), "rpy")
    check_finite(rpy, "rpy")
    cr, cp, cy = torch.cos(rpy).unbind(-1)
    sr, sp, sy = torch.sin(rpy).unbind(-1)
    rows = [
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    ]
    return torch.stack(rows, dim=-1).reshape(*rpy.shape[:-1], 3, 3)


def pose_from_xyz_rpy(
    xyz: torch.Tensor, rpy: torch.Tensor, *, name: str = "xyzrpy"
) -> pp.LieTensor:
    """SE3 from translations ``(..., 3)`` and RobotCar Euler angles ``(..., 3)``.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import pose_from_xyz_rpy, pose_to_matrix
        >>> P = pose_from_xyz_rpy(torch.tensor([10.0, 20, 0]), torch.tensor([0, 0, math.pi]))
        >>> pose_to_matrix(P)[:3, 3], round(float(pose_to_matrix(P)[0, 0]), 6)
        (tensor([10., 20.,  0.]), -1.0)
    """
    check_last_dims(xyz, (3,), f"{name} translation")
    return pose_from_rotation_translation(euler_to_matrix(rpy), xyz, name=name)
