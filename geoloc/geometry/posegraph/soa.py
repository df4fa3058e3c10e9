"""Pose algebra in component-first ("structure of arrays") layout, for the solver's hot loops.

Layout: the components come first and the batch last, so that every elementwise operation
runs over one long contiguous batch: a pose is ``(7, *batch)`` (rows ``tx ty tz qx qy qz
qw``), a vector ``(3, *batch)``, a matrix ``(r, c, *batch)``. Small matrix products are sums
of broadcast products over the inner index (:func:`mm`), which on a CPU is several times
faster than ``torch.bmm`` on millions of 3x3 or 6x6 matrices.

The conventions and formulas are those of :mod:`geoloc.geometry.lie` (tangent
``[rho, phi]``, right Jacobians, full SE(3) exponential), which is the batch-first reference
these kernels are tested against (tests/geometry/test_posegraph_solver.py).

Which function to use: poses :func:`compose`, :func:`invert`, :func:`se3_log`,
:func:`se3_exp`; rotations :func:`rotation_vector`, :func:`rotation_matrix`, :func:`qrot`;
Jacobians as matrices :func:`jr_inv_so3`, :func:`jr_inv_se3_blocks`, or applied transposed to
vectors :func:`jr_inv_so3_t_apply`, :func:`jr_inv_se3_t_apply` (angle functions shared
through :func:`so3_coefficients`); small linear algebra :func:`mm`, :func:`mt`, :func:`spd_solve`.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from geoloc.geometry.lie import (
    JR_INV_SERIES,
    ONE_MINUS_COS_SERIES,
    Q2_SERIES,
    Q3_SERIES,
    SERIES_ANGLE,
    THETA_MINUS_SIN_SERIES,
)

__all__ = [
    "So3Coefficients",
    "compose",
    "conjugate",
    "cross",
    "hat",
    "invert",
    "jr_inv_se3_blocks",
    "jr_inv_se3_t_apply",
    "jr_inv_so3",
    "jr_inv_so3_t_apply",
    "mm",
    "mt",
    "qmul",
    "qrot",
    "rotation_matrix",
    "rotation_vector",
    "se3_exp",
    "se3_log",
    "se3_log_tq",
    "so3_coefficients",
    "spd_solve",
]

# Above this size, spd_solve hands the systems to LAPACK (batch-first) instead.
_UNROLL_MAX = 12


def cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a x b`` for ``(3, *)`` vectors (written out: ``linalg.cross`` over dim 0 is slow)."""
    ax, ay, az = a
    bx, by, bz = b
    return torch.stack(
        [
            torch.addcmul(ay * bz, az, by, value=-1),
            torch.addcmul(az * bx, ax, bz, value=-1),
            torch.addcmul(ax * by, ay, bx, value=-1),
        ]
    )


def qmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    av, aw, bv, bw = a[:3], a[3:], b[:3], b[3:]
    v = aw * bv + bw * av + cross(av, bv)
    return torch.cat([v, aw * bw - (av * bv).sum(0, keepdim=True)])


def qrot(q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    v, w = q[:3], q[3:]
    t = 2.0 * cross(v, x)
    return x + w * t + cross(v, t)


def compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a b`` for poses ``(7, *)``."""
    return torch.cat([a[:3] + qrot(a[3:], b[:3]), qmul(a[3:], b[3:])])


def conjugate(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([-q[:3], q[3:]])


def invert(a: torch.Tensor) -> torch.Tensor:
    qi = torch.cat([-a[3:6], a[6:]])
    return torch.cat([-qrot(qi, a[:3]), qi])


def _theta(t2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    small = t2 < SERIES_ANGLE**2
    return small, torch.sqrt(torch.where(small, torch.ones_like(t2), t2))


def _series(small, t2, closed, c) -> torch.Tensor:
    return torch.where(small, c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3])), closed)


def rotation_vector(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(4, *)`` to its rotation vector ``(3, *)``, hemisphere ``w >= 0``."""
    q = torch.where(q[3:] < 0, -q, q)
    v, w = q[:3], q[3]
    s2 = (v * v).sum(0)
    small = s2 < torch.finfo(q.dtype).eps
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    w_safe = torch.where(small, w, torch.ones_like(w))
    ratio = torch.where(small, (1 - s2 / (3 * w_safe * w_safe)) / w_safe, torch.atan2(s, w) / s)
    return 2.0 * v * ratio


def _jinv_coefficient(t2: torch.Tensor) -> torch.Tensor:
    small, theta = _theta(t2)
    half = 0.5 * theta
    closed = 1 / (theta * theta) - torch.cos(half) / (2 * theta * torch.sin(half))
    return _series(small, t2, closed, JR_INV_SERIES)


def se3_log(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose ``(7, *)`` to ``(rho, phi)``, each ``(3, *)``."""
    return se3_log_tq(T[:3], T[3:])


def se3_log_tq(t: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`se3_log` of the pose with translation ``t`` ``(3, *)`` and quaternion ``q``."""
    phi = rotation_vector(q)
    c = _jinv_coefficient((phi * phi).sum(0))
    pt = cross(phi, t)
    return t - 0.5 * pt + c * cross(phi, pt), phi


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Tangent ``(6, *)`` ``[rho, phi]`` to a pose ``(7, *)``."""
    rho, phi = xi[:3], xi[3:]
    t2 = (phi * phi).sum(0)
    small, theta = _theta(t2)
    a = _series(small, t2, (1 - torch.cos(theta)) / (theta * theta), ONE_MINUS_COS_SERIES)
    b = _series(small, t2, (theta - torch.sin(theta)) / theta**3, THETA_MINUS_SIN_SERIES)
    pr = cross(phi, rho)
    t = rho + a * pr + b * cross(phi, pr)
    h2 = 0.25 * t2  # squared half angle
    half = 0.5 * theta
    sinc = torch.where(small, 1 - h2 / 6 * (1 - h2 / 20 * (1 - h2 / 42)), torch.sin(half) / half)
    cos = torch.where(small, 1 - h2 / 2 * (1 - h2 / 12 * (1 - h2 / 30)), torch.cos(half))
    return torch.cat([t, 0.5 * phi * sinc, cos[None]])


def hat(v: torch.Tensor) -> torch.Tensor:
    """``(3, *)`` to ``(3, 3, *)`` with ``hat(a) b = a x b``."""
    x, y, z = v
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o]).reshape(3, 3, *v.shape[1:])


def _eye_hat(e: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``e I + hat(v)`` as ``(3, 3, *)``, for ``e`` ``(*)`` and ``v`` ``(3, *)``, in one stack."""
    x, y, z = v
    return torch.stack([e, -z, y, z, e, -x, -y, x, e]).reshape(3, 3, *v.shape[1:])


def rotation_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(4, *)`` to ``(3, 3, *)``."""
    x, y, z, w = q
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]  # fmt: skip
    return torch.stack(rows).reshape(3, 3, *q.shape[1:])


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Matrix product ``(i, k, *) x (k, j, *) -> (i, j, *)``."""
    out = a[:, 0, None] * b[None, 0]
    for k in range(1, a.shape[1]):
        out = torch.addcmul(out, a[:, k, None], b[None, k])
    return out


def mt(a: torch.Tensor) -> torch.Tensor:
    """Transpose of ``(i, j, *)``."""
    return a.transpose(0, 1)


class So3Coefficients(NamedTuple):
    """The angle functions the Jacobians need, computed once per rotation vector ``phi``.

    ``t2 = theta^2``; ``cj`` with ``J_r^-1 = I + phi^/2 + cj phi^2``; ``c1, c2, c3`` the three
    coefficients of ``Q`` (Barfoot). All are even in ``phi``, so they serve ``-phi`` too.
    """

    t2: torch.Tensor
    cj: torch.Tensor
    c1: torch.Tensor
    c2: torch.Tensor
    c3: torch.Tensor

    def to(self, dtype: torch.dtype) -> So3Coefficients:
        return So3Coefficients(*(x.to(dtype) for x in self))


def so3_coefficients(phi: torch.Tensor) -> So3Coefficients:
    t2 = (phi * phi).sum(0)
    small, theta = _theta(t2)
    sin, cos = torch.sin(theta), torch.cos(theta)
    s2 = theta * theta
    s4 = s2 * s2
    half = 0.5 * theta
    cj = _series(small, t2, 1 / s2 - torch.cos(half) / (2 * theta * torch.sin(half)), JR_INV_SERIES)
    c1 = _series(small, t2, (theta - sin) / (theta * s2), THETA_MINUS_SIN_SERIES)
    c2 = _series(small, t2, (0.5 * s2 + cos - 1) / s4, Q2_SERIES)
    c3 = _series(small, t2, (2 * theta - 3 * sin + theta * cos) / (2 * s4 * theta), Q3_SERIES)
    return So3Coefficients(t2, cj, c1, c2, c3)


def jr_inv_so3(phi: torch.Tensor, coef: So3Coefficients | None = None) -> torch.Tensor:
    """``J_r^-1(phi) = I + phi^/2 + c phi^2`` as ``(3, 3, *)``."""
    coef = so3_coefficients(phi) if coef is None else coef
    base = _eye_hat(1 - coef.cj * coef.t2, 0.5 * phi)
    return torch.addcmul(base, phi[:, None], (coef.cj * phi)[None])


def _q_parts(rho: torch.Tensor, phi: torch.Tensor, coef: So3Coefficients):
    """``Q(rho, phi) = skew^ + c1 (rho phi^T + phi rho^T) - 2 c3 d phi phi^T + e I``.

    From ``d = phi . rho`` and the identities ``phi^ rho^ = rho phi^T - d I``,
    ``phi^ rho^ phi^ = -d phi^`` and ``u v^T - v u^T = (v x u)^`` applied to Barfoot's
    ``Q = rho^/2 + c1 (phi^rho^ + rho^phi^ + phi^rho^phi^) + c2 (phi^phi^rho^ + rho^phi^phi^
    - 3 phi^rho^phi^) + c3 (phi^rho^phi^phi^ + phi^phi^rho^phi^)``. Returns ``d, skew, e``.
    """
    d = (phi * rho).sum(0)
    skew = 0.5 * rho + coef.c2 * cross(phi, cross(phi, rho)) + (coef.c2 - coef.c1) * d * phi
    e = 2 * d * (coef.c3 * coef.t2 - coef.c1)
    return d, skew, e


def _q_matrix(rho: torch.Tensor, phi: torch.Tensor, coef: So3Coefficients) -> torch.Tensor:
    d, skew, e = _q_parts(rho, phi, coef)
    # c1 (rho phi^T + phi rho^T) - 2 c3 d phi phi^T = u phi^T + phi (u + v)^T.
    u = coef.c1 * rho
    v = (-2 * coef.c3 * d) * phi
    out = torch.addcmul(_eye_hat(e, skew), u[:, None], phi[None])
    return torch.addcmul(out, phi[:, None], (u + v)[None])


def jr_inv_se3_blocks(
    rho: torch.Tensor, phi: torch.Tensor, coef: So3Coefficients | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``J_r^-1([rho, phi]) = [[K, L], [0, K]]``: returns ``K`` and ``L``, each ``(3, 3, *)``.

    ``J_r(xi) = J_l(-xi)``, whose blocks are ``J_r(phi)`` and ``Q(-rho, -phi)``, so
    ``L = -K Q(-rho, -phi) K``.
    """
    coef = so3_coefficients(phi) if coef is None else coef
    K = jr_inv_so3(phi, coef)
    return K, -mm(mm(K, _q_matrix(-rho, -phi, coef)), K)


def jr_inv_so3_t_apply(
    phi: torch.Tensor, v: torch.Tensor, coef: So3Coefficients | None = None
) -> torch.Tensor:
    """``J_r^-1(phi)^T v`` without forming the matrix: ``(1 - c t^2) v - phi x v / 2 + c phi (phi . v)``."""
    coef = so3_coefficients(phi) if coef is None else coef
    cj = coef.cj
    return (1 - cj * coef.t2) * v - 0.5 * cross(phi, v) + cj * (phi * v).sum(0) * phi


def jr_inv_se3_t_apply(
    rho: torch.Tensor, phi: torch.Tensor, u: torch.Tensor, coef: So3Coefficients | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``J_r^-1([rho, phi])^T u`` for ``u`` ``(6, *)``, as its two halves, without matrices.

    With ``J_r^-1 = [[K, L], [0, K]]`` and ``L = -K Q K`` the result is
    ``(K^T u_t, K^T (u_r - Q^T K^T u_t))``, ``Q = Q(-rho, -phi)``.
    """
    coef = so3_coefficients(phi) if coef is None else coef
    kt = jr_inv_so3_t_apply(phi, u[:3], coef)
    rho_m, phi_m = -rho, -phi
    d, skew, e = _q_parts(rho_m, phi_m, coef)
    pk = (phi_m * kt).sum(0)
    qt = (
        -cross(skew, kt)
        + coef.c1 * (phi_m * (rho_m * kt).sum(0) + rho_m * pk)
        - 2 * coef.c3 * d * pk * phi_m
        + e * kt
    )
    return kt, jr_inv_so3_t_apply(phi, u[3:] - qt, coef)


def _cholesky_columns(A: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Cholesky factor of ``(s, s, *)`` SPD matrices: its columns ``L[j:, j]`` and ``1 / L[j, j]``.

    Products are fused into ``addcmul`` (one op instead of two: these kernels are bound by
    the per-op overhead, not by arithmetic).
    """
    s = A.shape[0]
    cols: list[torch.Tensor] = []
    inv_diag: list[torch.Tensor] = []
    for j in range(s):
        acc = A[j:, j]
        for k in range(j):
            acc = torch.addcmul(acc, cols[k][j - k :], cols[k][j - k], value=-1)
        inv = torch.rsqrt(acc[0])
        inv_diag.append(inv)
        cols.append(acc * inv)
    return cols, inv_diag


def spd_solve(A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve ``A x = rhs`` for SPD ``A`` ``(s, s, *)`` and ``rhs`` ``(s, r, *)``."""
    s = A.shape[0]
    if s > _UNROLL_MAX:
        batch = A.shape[2:]
        Ab = A.reshape(s, s, -1).permute(2, 0, 1)
        bb = rhs.reshape(s, rhs.shape[1], -1).permute(2, 0, 1)
        x = torch.cholesky_solve(bb, torch.linalg.cholesky(Ab))
        return x.permute(1, 2, 0).reshape(s, rhs.shape[1], *batch)
    cols, inv_diag = _cholesky_columns(A)
    ys: list[torch.Tensor] = []
    b = rhs
    for k in range(s):
        yk = b[0] * inv_diag[k]
        ys.append(yk)
        if k + 1 < s:
            b = torch.addcmul(b[1:], cols[k][1:, None], yk[None], value=-1)
    xs: list[torch.Tensor] = [ys[-1]] * s
    for i in range(s - 1, -1, -1):
        acc = ys[i]
        for k in range(i + 1, s):
            acc = torch.addcmul(acc, cols[i][k - i], xs[k], value=-1)
        xs[i] = acc * inv_diag[i]
    return torch.stack(xs)
