"""Between SE3 poses and the representations at the edges of the library.

A pose is a pypose ``SE3`` LieTensor ``[tx, ty, tz, qx, qy, qz, qw]``, camera-to-world,
metres. Files and other libraries use other forms; convert here, at the boundary:

- 4x4 homogeneous matrices (7-Scenes ``pose.txt``): :func:`matrix_to_pose`, :func:`pose_to_matrix`.
- translation plus quaternion in either order (TUM ``qx qy qz qw``; Cambridge Landmarks and
  kornia ``qw qx qy qz``): :func:`pose_from_translation_quaternion`,
  :func:`pose_to_translation_quaternion`.
- rotation matrix plus translation (RobotCar INS, NVM cameras): :func:`pose_from_rotation_translation`.
"""

from __future__ import annotations

from typing import Literal

import pypose as pp
import torch

from geoloc.geometry._validate import check_finite, check_last_dims, pose_data
from geoloc.geometry.quaternion import (
    quaternion_canonical,
    quaternion_from_matrix,
    quaternion_normalize,
    quaternion_to_matrix,
    quaternion_wxyz_to_xyzw,
    quaternion_xyzw_to_wxyz,
)

QuaternionOrder = Literal["xyzw", "wxyz"]

ORTHONORMAL_ATOL = 1e-4
"""Default tolerance on ``max |R^T R - I|`` (and on ``|det R - 1|``) for a rotation block."""

ORTHONORMALIZE_MAX = 1e-2
"""With ``orthonormalize=True``, rotation blocks off by up to this much are projected onto SO(3)."""

__all__ = [
    "ORTHONORMALIZE_MAX",
    "ORTHONORMAL_ATOL",
    "identity_pose",
    "matrix_to_pose",
    "pose_from_rotation_translation",
    "pose_from_translation_quaternion",
    "pose_to_matrix",
    "pose_to_translation_quaternion",
]


def identity_pose(
    *shape: int, dtype: torch.dtype | None = None, device: torch.device | str | None = None
) -> pp.LieTensor:
    """Identity poses of batch shape ``shape``.

    Examples:
        >>> from geoloc.geometry import identity_pose
        >>> identity_pose(2).tensor()
        tensor([[0., 0., 0., 0., 0., 0., 1.],
                [0., 0., 0., 0., 0., 0., 1.]])
    """
    return pp.identity_SE3(*shape, dtype=dtype, device=device)


def _orthonormality_error(R: torch.Tensor) -> torch.Tensor:
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    gram = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-1, -2))
    return torch.maximum(gram, (torch.linalg.det(R) - 1).abs())


def _nearest_rotation(R: torch.Tensor) -> torch.Tensor:
    U, _, Vh = torch.linalg.svd(R)
    d = torch.sign(torch.linalg.det(U @ Vh))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1))
    nearest: torch.Tensor = U @ D @ Vh
    return nearest


def _checked_rotation(
    R: torch.Tensor, name: str, orthonormalize: bool, atol: float
) -> torch.Tensor:
    err = _orthonormality_error(R)
    limit = max(atol, ORTHONORMALIZE_MAX) if orthonormalize else atol
    worst = float(err.max()) if err.numel() else 0.0
    if worst > limit:
        where = (
            ""
            if err.dim() == 0
            else f" (first at batch index {tuple(torch.nonzero(err > limit)[0].tolist())})"
        )
        hint = "" if orthonormalize else "; pass orthonormalize=True for slightly-off data"
        raise ValueError(
            f"{name}: rotation block is not orthonormal: max |R^T R - I| or |det R - 1| is "
            f"{worst:.3g} > {limit:.3g}{where}{hint}"
        )
    return _nearest_rotation(R) if orthonormalize else R


def pose_from_rotation_translation(
    R: torch.Tensor,
    t: torch.Tensor,
    *,
    orthonormalize: bool = False,
    atol: float = ORTHONORMAL_ATOL,
    name: str = "rotation",
) -> pp.LieTensor:
    """SE3 from rotation matrices ``(..., 3, 3)`` and translations ``(..., 3)``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import pose_from_rotation_translation
        >>> R = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90 deg about z
        >>> pose_from_rotation_translation(R, torch.tensor([1.0, 2, 3])).tensor().round(decimals=4)
        tensor([1.0000, 2.0000, 3.0000, 0.0000, 0.0000, 0.7071, 0.7071])
    """
    check_last_dims(R, (3, 3), name)
    check_last_dims(t, (3,), f"{name} translation")
    check_finite(R, name)
    check_finite(t, f"{name} translation")
    R = _checked_rotation(R, name, orthonormalize, atol)
    q = quaternion_from_matrix(R)
    return pp.SE3(torch.cat([t, q], dim=-1))


def matrix_to_pose(
    T: torch.Tensor,
    *,
    orthonormalize: bool = False,
    atol: float = ORTHONORMAL_ATOL,
    name: str = "T",
) -> pp.LieTensor:
    """``(..., 4, 4)`` homogeneous matrices to SE3.

    Raises ``ValueError`` on a wrong shape, NaN or inf, a bottom row other than
    ``[0, 0, 0, 1]``, or a rotation block whose ``max |R^T R - I|`` or ``|det R - 1|``
    exceeds ``atol``. ``orthonormalize=True`` projects blocks off by up to
    :data:`ORTHONORMALIZE_MAX` onto the nearest rotation (SVD) instead.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import matrix_to_pose, pose_to_matrix
        >>> T = torch.eye(4, dtype=torch.float64)
        >>> T[:3, 3] = torch.tensor([0.5, 0.0, 1.5])  # e.g. a 7-Scenes pose.txt
        >>> bool(torch.equal(pose_to_matrix(matrix_to_pose(T)), T))
        True
        >>> T[0, 0] = 1.1
        >>> matrix_to_pose(T)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: T: rotation block is not orthonormal: max |R^T R - I| or |det R - 1| is 0.21 ...
    """
    check_last_dims(T, (4, 4), name)
    check_finite(T, name)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
    bottom_err = float((T[..., 3, :] - bottom).abs().max()) if T.numel() else 0.0
    if bottom_err > atol:
        raise ValueError(f"{name}: bottom row must be [0, 0, 0, 1], off by {bottom_err:.3g}")
    return pose_from_rotation_translation(
        T[..., :3, :3], T[..., :3, 3], orthonormalize=orthonormalize, atol=atol, name=name
    )


def pose_to_matrix(P: pp.LieTensor) -> torch.Tensor:
    """SE3 to ``(..., 4, 4)`` homogeneous matrices.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import logq_to_pose, pose_to_matrix
        >>> pose_to_matrix(logq_to_pose(torch.tensor([1.0, 2, 3, 0, 0, 0])))
        tensor([[1., 0., 0., 1.],
                [0., 1., 0., 2.],
                [0., 0., 1., 3.],
                [0., 0., 0., 1.]])
    """
    x = pose_data(P, "P")
    R = quaternion_to_matrix(x[..., 3:])
    top = torch.cat([R, x[..., :3, None]], dim=-1)
    bottom = torch.zeros(*x.shape[:-1], 1, 4, dtype=x.dtype, device=x.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def pose_from_translation_quaternion(
    t: torch.Tensor, q: torch.Tensor, *, order: QuaternionOrder = "xyzw", name: str = "pose"
) -> pp.LieTensor:
    """SE3 from translations ``(..., 3)`` and quaternions ``(..., 4)`` in ``order``.

    The quaternion is normalized; a zero, NaN or infinite one raises ``ValueError``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import pose_from_translation_quaternion
        >>> t, q_wxyz = torch.tensor([1.0, 2, 3]), torch.tensor([2.0, 0, 0, 0])  # w first, not unit
        >>> pose_from_translation_quaternion(t, q_wxyz, order="wxyz").tensor()
        tensor([1., 2., 3., 0., 0., 0., 1.])
    """
    check_last_dims(t, (3,), f"{name} translation")
    check_last_dims(q, (4,), f"{name} quaternion")
    check_finite(t, f"{name} translation")
    check_finite(q, f"{name} quaternion")
    if order == "wxyz":
        q = quaternion_wxyz_to_xyzw(q)
    elif order != "xyzw":
        raise ValueError(f"order: expected 'xyzw' or 'wxyz', got {order!r}")
    norm = torch.linalg.vector_norm(q, dim=-1)
    if q.numel() and float(norm.min()) < 1e-8:
        raise ValueError(f"{name} quaternion: a quaternion has (near) zero norm")
    return pp.SE3(torch.cat([t, quaternion_normalize(q)], dim=-1))


def pose_to_translation_quaternion(
    P: pp.LieTensor, *, order: QuaternionOrder = "xyzw"
) -> tuple[torch.Tensor, torch.Tensor]:
    """SE3 to ``(t, q)``, the quaternion unit, canonical (``w >= 0``) and in ``order``.

    Examples:
        >>> import pypose as pp
        >>> from geoloc.geometry import pose_to_translation_quaternion
        >>> t, q = pose_to_translation_quaternion(pp.randn_SE3(5), order="wxyz")
        >>> t.shape, q.shape, bool((q[:, 0] >= 0).all())
        (torch.Size([5, 3]), torch.Size([5, 4]), True)
    """
    x = pose_data(P, "P")
    q = quaternion_canonical(quaternion_normalize(x[..., 3:]))
    if order == "wxyz":
        q = quaternion_xyzw_to_wxyz(q)
    elif order != "xyzw":
        raise ValueError(f"order: expected 'xyzw' or 'wxyz', got {order!r}")
    return x[..., :3], q
