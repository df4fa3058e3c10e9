"""Changes of convention between geoloc's poses and those of other tools.

geoloc's pose is camera-to-world with the OpenCV camera (x right, y down, z forward). Other
tools store other things; each conversion is written here once:

- world-to-camera ``(q, t)`` with ``x_c = R(q) x_w + t`` (COLMAP's ``images.txt`` and
  ``images.bin``, hloc's pose lists, w-first quaternions): :func:`pose_from_world_to_camera`
  and back, :func:`pose_to_world_to_camera`. The camera-to-world pose is
  ``(R^T, -R^T t)``: its translation is the camera centre.
- the OpenGL camera (x right, y up, z backwards: nerfstudio, instant-ngp and ARKit
  ``transform_matrix``): :func:`opengl_to_opencv` turns the camera half a turn about its x
  axis, ``P diag(1, -1, -1)``; the same function converts back.
- gravity: :func:`gravity_alignment` is the world rotation that turns a given "up" vector
  into ``-y`` (geoloc's gravity-aligned world, y down like the camera, so that a level
  camera looking along ``+z`` is the identity, as in the synthetic scenes);
  :func:`mean_camera_up` estimates "up" from handheld cameras. Apply a world change ``G``
  as ``compose(G, P)``.

Which function to use: the four above; :data:`UNIT_QUATERNION_ATOL` is how far from 1 a
stored quaternion's norm may be before a reader calls it corrupt.
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import check_finite, check_last_dims, pose_data
from geoloc.geometry.composition import compose, invert
from geoloc.geometry.conversions import pose_to_translation_quaternion
from geoloc.geometry.quaternion import (
    quaternion_normalize,
    quaternion_rotate,
    quaternion_wxyz_to_xyzw,
)

__all__ = [
    "UNIT_QUATERNION_ATOL",
    "gravity_alignment",
    "mean_camera_up",
    "opengl_to_opencv",
    "pose_from_world_to_camera",
    "pose_to_world_to_camera",
]

UNIT_QUATERNION_ATOL = 1e-5
"""A stored rotation quaternion whose norm is off 1 by more than this is not a rotation.

Files written with six significant digits (older COLMAP text models) are off by about
``1e-6``; a larger defect means the numbers are not a unit quaternion at all.
"""

_MIN_UP_AGREEMENT = 0.5


def _check_unit(q: torch.Tensor, name: str, atol: float) -> None:
    off = (torch.linalg.vector_norm(q, dim=-1) - 1).abs()
    if q.numel() and float(off.max()) > atol:
        first = tuple(torch.nonzero(off > atol)[0].tolist()) if off.dim() else ()
        where = f" (first at batch index {first})" if first else ""
        raise ValueError(
            f"{name}: not a unit quaternion: its norm is off 1 by {float(off.max()):.3g} "
            f"> {atol:.3g}{where}"
        )


def pose_from_world_to_camera(
    q_wxyz: torch.Tensor,
    t: torch.Tensor,
    *,
    atol: float = UNIT_QUATERNION_ATOL,
    name: str = "world-to-camera pose",
) -> pp.LieTensor:
    """Camera-to-world SE3 from world-to-camera quaternions ``(..., 4)`` (w first) and ``(..., 3)``.

    ``x_c = R(q) x_w + t`` (COLMAP, hloc). The quaternion must be unit within ``atol``
    (``ValueError`` otherwise); it is normalized.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import pose_from_world_to_camera
        >>> q = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # no rotation
        >>> P = pose_from_world_to_camera(q, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
        >>> P.tensor().tolist()  # the camera centre is -t
        [-1.0, -2.0, -3.0, -0.0, -0.0, -0.0, 1.0]
    """
    check_last_dims(q_wxyz, (4,), f"{name} quaternion")
    check_last_dims(t, (3,), f"{name} translation")
    check_finite(q_wxyz, f"{name} quaternion")
    check_finite(t, f"{name} translation")
    _check_unit(q_wxyz, f"{name} quaternion", atol)
    q = quaternion_normalize(quaternion_wxyz_to_xyzw(q_wxyz))
    batch = torch.broadcast_shapes(q.shape[:-1], t.shape[:-1])  # type: ignore[no-untyped-call]
    world_to_camera = pp.SE3(torch.cat([t.expand(*batch, 3), q.expand(*batch, 4)], dim=-1))
    return invert(world_to_camera)


def pose_to_world_to_camera(P: pp.LieTensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(q_wxyz (..., 4), t (..., 3))`` of camera-to-world poses, the inverse of
    :func:`pose_from_world_to_camera`; the quaternion is unit with ``w >= 0``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import pose_from_translation_quaternion, pose_to_world_to_camera
        >>> centre = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
        >>> P = pose_from_translation_quaternion(centre, torch.tensor([0.0, 0, 0, 1]).double())
        >>> pose_to_world_to_camera(P)[1]  # the world origin seen from the camera
        tensor([-0., -0., -2.], dtype=torch.float64)
    """
    pose_data(P, "P")
    t, q = pose_to_translation_quaternion(invert(P), order="wxyz")
    return q, t


def opengl_to_opencv(P: pp.LieTensor) -> pp.LieTensor:
    """Camera-to-world poses of an OpenGL camera (x right, y up, z backwards) as OpenCV ones.

    The camera turns half a turn about its own x axis: ``P diag(1, -1, -1)``; the centre does
    not move. The map is its own inverse, so it also converts back.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import identity_pose, opengl_to_opencv, pose_to_matrix
        >>> pose_to_matrix(opengl_to_opencv(identity_pose(dtype=torch.float64)))[:3, :3]
        tensor([[ 1.,  0.,  0.],
                [ 0., -1.,  0.],
                [ 0.,  0., -1.]], dtype=torch.float64)
    """
    x = pose_data(P, "P")
    flip = torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype=x.dtype, device=x.device)
    return compose(P, pp.SE3(flip))


def _quaternion_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The unit quaternion of the smallest rotation taking unit vector ``a (3,)`` to ``b (3,)``."""
    cos = float(torch.dot(a, b))
    if cos < -1 + 1e-12:
        # Opposite: half a turn about the axis perpendicular to a nearest to the least-used one.
        e = torch.zeros_like(a)
        e[int(torch.argmin(a.abs()))] = 1
        axis = e - torch.dot(e, a) * a
        return torch.cat([axis / torch.linalg.vector_norm(axis), a.new_zeros(1)])
    q = torch.cat([torch.linalg.cross(a, b), a.new_tensor([1 + cos])])
    return quaternion_normalize(q)


def gravity_alignment(up: torch.Tensor) -> pp.LieTensor:
    """The world change ``G`` (a rotation about the origin) that turns world vector ``up (3,)``
    into ``-y``; apply it as ``compose(G, P)``.

    It is the smallest such rotation; when ``up`` is ``+y`` it is half a turn about x.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import gravity_alignment, transform_points
        >>> G = gravity_alignment(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))  # z up
        >>> transform_points(G, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)).round(decimals=12)
        tensor([ 0., -1.,  0.], dtype=torch.float64)
    """
    check_last_dims(up, (3,), "up")
    check_finite(up, "up")
    if up.dim() != 1:
        raise ValueError(f"up: expected one vector of shape (3,), got {tuple(up.shape)}")
    norm = float(torch.linalg.vector_norm(up))
    if norm < 1e-9:
        raise ValueError("up: the vector has (near) zero length")
    down = up.new_tensor([0.0, -1.0, 0.0])
    q = _quaternion_between(up / norm, down)
    return pp.SE3(torch.cat([up.new_zeros(3), q]))


def mean_camera_up(P: pp.LieTensor) -> torch.Tensor:
    """The unit mean "up" direction ``(3,)`` of camera-to-world poses ``(M,)``, in world axes.

    A camera's up is its ``-y`` axis. For a handheld or vehicle capture, whose cameras are
    held about level, this estimates the direction opposite to gravity. ``ValueError`` when
    the cameras' up vectors disagree so much that their mean is shorter than 0.5.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import identity_pose, mean_camera_up
        >>> mean_camera_up(identity_pose(3, dtype=torch.float64))
        tensor([ 0., -1.,  0.], dtype=torch.float64)
    """
    x = pose_data(P, "P")
    if x.dim() != 2 or x.shape[0] == 0:
        raise ValueError(
            f"P: expected a batch of poses (M,), got batch shape {tuple(x.shape[:-1])}"
        )
    camera_up = x.new_tensor([0.0, -1.0, 0.0]).expand(x.shape[0], 3)
    mean = quaternion_rotate(x[:, 3:], camera_up).mean(0)
    length = float(torch.linalg.vector_norm(mean))
    if length < _MIN_UP_AGREEMENT:
        raise ValueError(
            f"P: the cameras' up directions disagree (their mean has length {length:.3g} < "
            f"{_MIN_UP_AGREEMENT}); gravity cannot be estimated from them"
        )
    unit: torch.Tensor = mean / length
    return unit
