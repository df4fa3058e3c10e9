"""Unit quaternions as plain tensors, stored ``(..., 4)`` as ``[qx, qy, qz, qw]`` (pypose order).

These are the primitives under :mod:`geoloc.geometry`; they are written with ordinary
torch operations so that autograd gives true derivatives of the stored numbers (pypose's
own LieTensor operators return tangent-space gradients, which ``gradcheck`` rejects).

Conventions: Hamilton product, ``q`` and ``-q`` are the same rotation, the canonical
hemisphere is ``w >= 0`` (ties at ``w == 0`` broken by making the first non-zero
vector component positive). The log of a unit quaternion ``q = (v, w)`` is
``log q = (v / |v|) * atan2(|v|, w)``, which equals ``(v/|v|) arccos(w)`` and is half
the rotation vector; it is computed with ``atan2`` so it stays exact near the identity.

Layout: the components are on the last axis, ``(..., 4)`` (default, ``dim=-1``); the algebra
functions also take ``dim=0`` for component-first batches ``(4, ...)``, the layout in which
PoseGraph's torch solver keeps each component as one contiguous batch. Both layouts run the
same code.
"""

from __future__ import annotations

import torch

__all__ = [
    "cross",
    "quaternion_canonical",
    "quaternion_conjugate",
    "quaternion_exp",
    "quaternion_from_matrix",
    "quaternion_log",
    "quaternion_multiply",
    "quaternion_normalize",
    "quaternion_rotate",
    "quaternion_slerp",
    "quaternion_to_matrix",
    "quaternion_wxyz_to_xyzw",
    "quaternion_xyzw_to_wxyz",
]


def _small(x: torch.Tensor) -> torch.Tensor:
    """Threshold on a squared norm below which a Taylor series replaces the closed form."""
    return x < torch.finfo(x.dtype).eps


def quaternion_xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    """Reorder ``[x, y, z, w]`` to ``[w, x, y, z]`` (kornia, Cambridge Landmarks)."""
    return torch.cat([q[..., 3:4], q[..., :3]], dim=-1)


def quaternion_wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    """Reorder ``[w, x, y, z]`` (kornia, Cambridge Landmarks) to ``[x, y, z, w]``."""
    return torch.cat([q[..., 1:4], q[..., 0:1]], dim=-1)


def quaternion_normalize(q: torch.Tensor) -> torch.Tensor:
    """Scale to unit norm."""
    unit: torch.Tensor = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return unit


def cross(a: torch.Tensor, b: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``a x b`` for 3-vectors on axis ``dim`` (written out: ``linalg.cross`` over a leading
    axis is slow, and fused multiply-adds keep the operation count low)."""
    ax, ay, az = a.unbind(dim)
    bx, by, bz = b.unbind(dim)
    return torch.stack(
        [
            torch.addcmul(ay * bz, az, by, value=-1),
            torch.addcmul(az * bx, ax, bz, value=-1),
            torch.addcmul(ax * by, ay, bx, value=-1),
        ],
        dim,
    )


def quaternion_canonical(q: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """The representative of ``{q, -q}`` with ``w >= 0``; at ``w == 0`` the first non-zero of x, y, z is > 0."""
    w = q.select(dim, 3)
    v = q.narrow(dim, 0, 3)
    first_nonzero = torch.argmax((v != 0).to(torch.int8), dim=dim, keepdim=True)
    lead = torch.gather(v, dim, first_nonzero).squeeze(dim)
    flip = (w < 0) | ((w == 0) & (lead < 0))
    return torch.where(flip.unsqueeze(dim), -q, q)


def quaternion_conjugate(q: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """The inverse of a unit quaternion."""
    return torch.cat([-q.narrow(dim, 0, 3), q.narrow(dim, 3, 1)], dim)


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Hamilton product ``a b`` (rotate by ``b`` first, then by ``a``)."""
    a, b = torch.broadcast_tensors(a, b)  # type: ignore[no-untyped-call]
    av, aw = a.narrow(dim, 0, 3), a.narrow(dim, 3, 1)
    bv, bw = b.narrow(dim, 0, 3), b.narrow(dim, 3, 1)
    v = aw * bv + bw * av + cross(av, bv, dim)
    w = aw * bw - (av * bv).sum(dim, keepdim=True)
    return torch.cat([v, w], dim)


def quaternion_rotate(q: torch.Tensor, x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Rotate 3-vectors ``x`` by unit quaternions ``q`` (``q x q^*``)."""
    v, w = q.narrow(dim, 0, 3), q.narrow(dim, 3, 1)
    v, x = torch.broadcast_tensors(v, x)  # type: ignore[no-untyped-call]
    t = 2.0 * cross(v, x, dim)
    return x + w * t + cross(v, t, dim)


def _unflatten_3x3(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Axis ``dim`` of 9 entries (row-major) as two axes ``(3, 3)``."""
    matrix: torch.Tensor = x.unflatten(dim, (3, 3))  # type: ignore[no-untyped-call]
    return matrix


def quaternion_to_matrix(q: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Unit quaternion to a rotation matrix, ``(..., 3, 3)`` (``dim=0``: ``(3, 3, ...)``)."""
    x, y, z, w = q.unbind(dim)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz),
        2 * (xy - wz),
        2 * (xz + wy),
        2 * (xy + wz),
        1 - 2 * (xx + zz),
        2 * (yz - wx),
        2 * (xz - wy),
        2 * (yz + wx),
        1 - 2 * (xx + yy),
    ]
    return _unflatten_3x3(torch.stack(rows, dim), dim)


def quaternion_from_matrix(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``(..., 3, 3)`` to a canonical unit quaternion.

    Shepperd's method: of the four algebraically equal formulas, each element uses the
    one whose pivot (``w``, ``x``, ``y`` or ``z``) is largest, so no division is by a
    small number, which keeps it exact near 180 degrees.
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # w^2, x^2, y^2, z^2 order like trace, m00, m11, m22: pick the largest as pivot.
    pivots = torch.stack([trace, m00, m11, m22], dim=-1)
    choice = torch.argmax(pivots, dim=-1)

    def candidate(s2: torch.Tensor, parts: list[torch.Tensor]) -> torch.Tensor:
        s = 2 * torch.sqrt(torch.clamp(s2, min=torch.finfo(R.dtype).tiny))  # s = 4 * pivot
        return torch.stack(parts, dim=-1) / s.unsqueeze(-1)

    # Each candidate is [x, y, z, w].
    qw = candidate(1 + trace, [m21 - m12, m02 - m20, m10 - m01, 1 + trace])
    qx = candidate(1 + m00 - m11 - m22, [1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12])
    qy = candidate(1 - m00 + m11 - m22, [m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20])
    qz = candidate(1 - m00 - m11 + m22, [m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01])
    stacked = torch.stack([qw, qx, qy, qz], dim=-2)
    q = torch.gather(stacked, -2, choice[..., None, None].expand(*choice.shape, 1, 4)).squeeze(-2)
    return quaternion_canonical(quaternion_normalize(q))


def quaternion_log(q: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Log of a unit quaternion, hemisphere ``w >= 0`` first: ``(..., 4) -> (..., 3)``.

    ``|log q|`` is half the rotation angle, in ``[0, pi/2]``.
    """
    q = quaternion_canonical(q, dim)
    v, w = q.narrow(dim, 0, 3), q.narrow(dim, 3, 1)
    s2 = (v * v).sum(dim, keepdim=True)
    small = _small(s2)
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    # atan2(s, w) / s, with its Taylor series (1/w)(1 - s^2 / (3 w^2)) where s is tiny.
    w_safe = torch.where(small, w, torch.ones_like(w))
    series = (1 - s2 / (3 * w_safe * w_safe)) / w_safe
    ratio = torch.where(small, series, torch.atan2(s, w) / s)
    return v * ratio


def quaternion_exp(u: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Inverse of :func:`quaternion_log`: ``(..., 3) -> (..., 4)`` unit quaternion."""
    t2 = (u * u).sum(dim, keepdim=True)
    small = _small(t2)
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    sinc = torch.where(small, 1 - t2 / 6, torch.sin(t) / t)
    cos = torch.where(small, 1 - t2 / 2, torch.cos(t))
    return torch.cat([u * sinc, cos], dim)


def quaternion_slerp(q0: torch.Tensor, q1: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Spherical linear interpolation along the shorter arc; ``tau`` broadcasts as ``(...)``.

    ``q0 exp(tau log(q0^* q1))``: the log/exp pair is exact for nearly equal rotations.
    """
    delta = quaternion_multiply(quaternion_conjugate(q0), q1)
    step = quaternion_exp(quaternion_log(delta) * tau.unsqueeze(-1))
    return quaternion_multiply(q0, step)
