"""The ``[t, log q]`` 6-vector in which the paper regresses and compares poses.

``pose_to_logq(P) = [t, log q]`` with ``q`` moved to the hemisphere ``w >= 0`` and
``log q = (v / |v|) arccos(w)``, half the rotation vector (so ``|log q| <= pi/2``).
``logq_to_pose`` is its inverse for every 6-vector (any ``log q``, also beyond ``pi/2``,
is a valid rotation), which is how network outputs become poses.
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import check_last_dims, pose_data
from geoloc.geometry.quaternion import quaternion_exp, quaternion_log, quaternion_normalize

__all__ = ["logq_to_pose", "pose_to_logq"]


def pose_to_logq(P: pp.LieTensor) -> torch.Tensor:
    """SE3 ``(...)`` to ``(..., 6)`` vectors ``[tx, ty, tz, log q]``.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import pose_from_translation_quaternion, pose_to_logq
        >>> s = math.sqrt(0.5)
        >>> q = torch.tensor([0, 0, -s, -s])  # 90 deg about z, on the w < 0 hemisphere
        >>> P = pose_from_translation_quaternion(torch.tensor([1.0, 2, 3]), q)
        >>> torch.allclose(pose_to_logq(P), torch.tensor([1, 2, 3, 0, 0, math.pi / 4]))
        True
    """
    x = pose_data(P, "P")
    return torch.cat([x[..., :3], quaternion_log(quaternion_normalize(x[..., 3:]))], dim=-1)


def logq_to_pose(v: torch.Tensor) -> pp.LieTensor:
    """``(..., 6)`` vectors ``[t, log q]`` to SE3.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import logq_to_pose
        >>> P = logq_to_pose(torch.tensor([0.0, 0, 0, 0, 0, math.pi / 4]))  # half of 90 deg
        >>> P.tensor().round(decimals=4)  # [t, qx qy qz qw]
        tensor([0.0000, 0.0000, 0.0000, 0.0000, 0.0000, 0.7071, 0.7071])
    """
    check_last_dims(v, (6,), "v")
    return pp.SE3(torch.cat([v[..., :3], quaternion_exp(v[..., 3:])], dim=-1))
