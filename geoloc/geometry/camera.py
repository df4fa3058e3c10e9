"""The pinhole camera: pixels and depth to points, points to pixels, OpenCV's pose vectors.

Conventions: ``K`` is the ``3x3`` intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``
with OpenCV's pixel centres (the top-left pixel's centre is ``(0, 0)``); pixel coordinates
are ``(u, v)`` = (column, row); depth is z-depth along the camera's forward axis. The camera
frame is x right, y down, z forward; poses are camera-to-world. OpenCV's ``solvePnP`` works
with the world-to-camera motion ``x_c = R(rvec) x_w + tvec``, ``rvec`` a rotation vector
(axis times angle, radians).

Which function to use:

- pixels with depth to camera-frame points: :func:`backproject_pixels`; to world points:
  :func:`transform_points` of the camera's pose on the result
- world points to pixels (and their depths): :func:`project_points`; world points into the
  camera frame: :func:`world_to_camera_points`
- a pose to OpenCV's ``(rvec, tvec)`` and back: :func:`pose_to_rvec_tvec`,
  :func:`pose_from_rvec_tvec`
- where cameras look: :func:`viewing_directions` (the forward axes in world axes), the angle
  between two directions: :func:`direction_angles_deg`
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import check_finite, check_last_dims, pose_data
from geoloc.geometry.composition import invert, transform_points
from geoloc.geometry.frames import pose_from_world_to_camera, pose_to_world_to_camera
from geoloc.geometry.quaternion import (
    quaternion_exp,
    quaternion_log,
    quaternion_wxyz_to_xyzw,
    quaternion_xyzw_to_wxyz,
)

__all__ = [
    "backproject_pixels",
    "direction_angles_deg",
    "pose_from_rvec_tvec",
    "pose_to_rvec_tvec",
    "project_points",
    "viewing_directions",
    "world_to_camera_points",
]


def _check_k(K: torch.Tensor) -> None:
    if K.shape != (3, 3):
        raise ValueError(f"K: expected a 3x3 intrinsic matrix, got shape {tuple(K.shape)}")
    check_finite(K, "K")
    if not (float(K[0, 0]) > 0 and float(K[1, 1]) > 0):
        raise ValueError(
            f"K: focal lengths must be > 0, got fx={float(K[0, 0])}, fy={float(K[1, 1])}"
        )


def backproject_pixels(K: torch.Tensor, uv: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Camera-frame points ``(N, 3)`` at z-depths ``z`` ``(N,)`` on the rays of pixels ``uv`` ``(N, 2)``.

    Examples:
        >>> import torch
        >>> K = torch.tensor([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
        >>> backproject_pixels(K, torch.tensor([[150.0, 40.0]]), torch.tensor([2.0]))
        tensor([[2., 0., 2.]])
    """
    _check_k(K)
    check_last_dims(uv, (2,), "uv")
    if z.shape != uv.shape[:-1]:
        raise ValueError(f"z: expected shape {tuple(uv.shape[:-1])}, got {tuple(z.shape)}")
    K = K.to(uv.dtype)
    x = (uv[..., 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[..., 1] - K[1, 2]) / K[1, 1] * z
    return torch.stack([x, y, z], dim=-1)


def world_to_camera_points(P: pp.LieTensor, points: torch.Tensor) -> torch.Tensor:
    """World points ``(..., 3)`` in the frame of the camera whose camera-to-world pose is ``P``."""
    return transform_points(invert(P), points)


def project_points(
    K: torch.Tensor, P: pp.LieTensor, points: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels ``(N, 2)`` and z-depths ``(N,)`` of world points ``(N, 3)`` seen by the camera ``P``.

    Points at or behind the camera (``z <= 0``) get non-finite or meaningless pixels: check
    the depths.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import identity_pose
        >>> K = torch.tensor([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]], dtype=torch.float64)
        >>> uv, z = project_points(K, identity_pose(dtype=torch.float64),
        ...                        torch.tensor([[2.0, 0.0, 2.0]], dtype=torch.float64))
        >>> uv, z
        (tensor([[150.,  40.]], dtype=torch.float64), tensor([2.], dtype=torch.float64))
    """
    _check_k(K)
    check_last_dims(points, (3,), "points")
    pc = world_to_camera_points(P, points)
    K = K.to(pc.dtype)
    z = pc[..., 2]
    u = pc[..., 0] / z * K[0, 0] + K[0, 2]
    v = pc[..., 1] / z * K[1, 1] + K[1, 2]
    return torch.stack([u, v], dim=-1), z


def pose_to_rvec_tvec(P: pp.LieTensor) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV's ``(rvec, tvec)`` (each ``(..., 3)``) of camera-to-world poses: the world-to-camera
    motion ``x_c = R(rvec) x_w + tvec``, as ``cv2.solvePnP`` takes and returns it."""
    pose_data(P, "P")
    q_wxyz, t = pose_to_world_to_camera(P)
    return 2.0 * quaternion_log(quaternion_wxyz_to_xyzw(q_wxyz)), t


def pose_from_rvec_tvec(rvec: torch.Tensor, tvec: torch.Tensor) -> pp.LieTensor:
    """The camera-to-world pose of OpenCV's world-to-camera ``(rvec, tvec)`` (each ``(..., 3)``).

    Examples:
        >>> import torch
        >>> P = pose_from_rvec_tvec(torch.zeros(3, dtype=torch.float64),
        ...                         torch.tensor([0.0, 0.0, -2.0], dtype=torch.float64))
        >>> P.translation().tolist() == [0.0, 0.0, 2.0]  # the camera centre
        True
    """
    check_last_dims(rvec, (3,), "rvec")
    check_last_dims(tvec, (3,), "tvec")
    check_finite(rvec, "rvec")
    check_finite(tvec, "tvec")
    q_wxyz = quaternion_xyzw_to_wxyz(quaternion_exp(rvec / 2.0))
    return pose_from_world_to_camera(q_wxyz, tvec, name="rvec/tvec pose")


def viewing_directions(P: pp.LieTensor) -> torch.Tensor:
    """Unit viewing directions ``(..., 3)``: each camera's forward (``+z``) axis in world axes,
    for camera-to-world poses ``(...)``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import identity_pose
        >>> viewing_directions(identity_pose(1, dtype=torch.float64))
        tensor([[0., 0., 1.]], dtype=torch.float64)
    """
    x = pose_data(P, "P")
    forward = torch.zeros(*x.shape[:-1], 3, dtype=x.dtype, device=x.device)
    forward[..., 2] = 1.0
    directions: torch.Tensor = pp.SO3(x[..., 3:]).Act(forward)
    return directions


def direction_angles_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angles in degrees between unit directions ``a`` and ``b`` ``(..., 3)`` (broadcast)."""
    check_last_dims(a, (3,), "a")
    check_last_dims(b, (3,), "b")
    cos = (a * b).sum(-1).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.arccos(cos))
