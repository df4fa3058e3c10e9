"""SE(3) exponential, logarithm, composition, adjoint and Jacobians in plain torch.

Conventions:

- Poses are ``(..., 7)`` storage tensors ``[tx, ty, tz, qx, qy, qz, qw]`` (what
  ``P.tensor()`` of a pypose SE3 holds); rotations also appear as ``(..., 3)`` rotation
  vectors ``phi`` (angle times axis).
- A tangent vector is ``xi = [rho, phi]``, translation part first, like pypose's ``se3``.
  GTSAM's ``Pose3`` orders its tangent ``[phi, rho]`` (rotation first); reorder at that
  boundary with :func:`tangent_to_gtsam` / :func:`tangent_from_gtsam`.
- ``se3_exp`` is the full SE(3) exponential (translation ``J_l(phi) rho``), the same map as
  GTSAM's ``Pose3::Expmap`` in its pip build (checked in tests/geometry/test_lie.py) and as
  pypose's ``se3.Exp``. ``se3_log`` is its inverse with ``|phi| <= pi``.
- Perturbations are on the right: ``T Exp(delta)``; the Jacobians here are the right
  Jacobians, ``Log(Exp(xi) Exp(delta)) = xi + J_r^-1(xi) delta + O(|delta|^2)``.
- ``se3_adjoint(T)`` is the 6x6 matrix with ``T Exp(xi) T^-1 = Exp(Ad_T xi)``; in
  ``[rho, phi]`` order it is ``[[R, t^ R], [0, R]]``.

Layout: ``dim`` is the axis of the components. The default ``-1`` is the layout above
(matrices ``(..., r, c)``); ``dim=0`` is component-first, ``(7, ...)``, ``(3, ...)``,
matrices ``(r, c, ...)``: PoseGraph's torch solver computes in it, each component one
contiguous batch, and small matrix products as broadcast multiply-adds (:func:`mm`), several
times faster on a CPU than ``torch.bmm`` on millions of 3x3 matrices. The formulas are
written once, component-first; ``dim=-1`` moves the component axis there and back (views).

Every coefficient that is ``0/0`` at the identity switches to its Taylor series below a
small angle, so values and first derivatives stay exact there (autograd included). The
thresholds and series are public: PoseGraph's compiled kernel evaluates the same ones.

Which function to use:

- tangent vector to pose and back: :func:`se3_exp`, :func:`se3_log` (:func:`se3_log_tq` for
  a pose given as translation and quaternion), :func:`so3_log`
- compose, invert, move a pose by a tangent step: :func:`se3_compose`, :func:`se3_inverse`,
  :func:`retract` (``T Exp(delta)``)
- linearize a residual ``Log(...)``: :func:`se3_right_jacobian_inverse` (or its blocks,
  :func:`se3_right_jacobian_inverse_blocks`), :func:`so3_right_jacobian_inverse`,
  :func:`se3_adjoint`; their transposes applied to vectors without forming matrices,
  :func:`se3_right_jacobian_inverse_t`, :func:`so3_right_jacobian_inverse_t`; the angle
  functions they share, computed once: :func:`so3_coefficients`
- skew matrices :func:`hat`; component-first matrix products :func:`mm`, :func:`mt`
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from geoloc.geometry.quaternion import (
    cross,
    quaternion_conjugate,
    quaternion_exp,
    quaternion_log,
    quaternion_multiply,
    quaternion_rotate,
    quaternion_to_matrix,
)

__all__ = [
    "JR_INV_SERIES",
    "ONE_MINUS_COS_SERIES",
    "Q2_SERIES",
    "Q3_SERIES",
    "SERIES_ANGLE",
    "THETA_MINUS_SIN_SERIES",
    "So3Coefficients",
    "hat",
    "mm",
    "mt",
    "retract",
    "se3_adjoint",
    "se3_compose",
    "se3_exp",
    "se3_inverse",
    "se3_log",
    "se3_log_tq",
    "se3_right_jacobian_inverse",
    "se3_right_jacobian_inverse_blocks",
    "se3_right_jacobian_inverse_t",
    "so3_coefficients",
    "so3_log",
    "so3_right_jacobian_inverse",
    "so3_right_jacobian_inverse_t",
    "tangent_from_gtsam",
    "tangent_to_gtsam",
]

# Below this angle (radians) the closed forms lose digits to cancellation; the series used
# instead stop at theta^6 terms, whose remainder is below 1e-14 relative there.
SERIES_ANGLE = 0.1

# Taylor coefficients, in powers of theta^2, of the angle functions that are 0/0 at theta = 0:
# (1 - cos) / theta^2, (theta - sin) / theta^3, (theta^2 / 2 + cos - 1) / theta^4,
# (2 theta - 3 sin + theta cos) / (2 theta^5) and 1 / theta^2 - cot(theta / 2) / (2 theta).
ONE_MINUS_COS_SERIES = (1 / 2, -1 / 24, 1 / 720, -1 / 40320)
THETA_MINUS_SIN_SERIES = (1 / 6, -1 / 120, 1 / 5040, -1 / 362880)
Q2_SERIES = (1 / 24, -1 / 720, 1 / 40320, -1 / 3628800)
Q3_SERIES = (1 / 120, -1 / 2520, 1 / 120960, -1 / 9979200)
JR_INV_SERIES = (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600)


def _first(x: torch.Tensor, dim: int) -> torch.Tensor:
    return x if dim == 0 else x.movedim(dim, 0)


def _back(x: torch.Tensor, dim: int) -> torch.Tensor:
    """A component-first vector back to axis ``dim``."""
    return x if dim == 0 else x.movedim(0, dim)


def _matrix_back(m: torch.Tensor, dim: int) -> torch.Tensor:
    """A component-first matrix ``(r, c, ...)`` back to ``(..., r, c)`` unless ``dim == 0``."""
    return m if dim == 0 else m.movedim((0, 1), (-2, -1))


def _theta(t2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A mask of small angles and ``theta`` made safe (1) where small.

    Closed forms must use the safe ``theta`` only (never ``theta^2`` itself), so that the
    branch ``torch.where`` discards has finite values and finite gradients.
    """
    small = t2 < SERIES_ANGLE**2
    return small, torch.sqrt(torch.where(small, torch.ones_like(t2), t2))


def _series(
    small: torch.Tensor, t2: torch.Tensor, closed: torch.Tensor, c: tuple[float, ...]
) -> torch.Tensor:
    return torch.where(small, c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3])), closed)


def _jinv_coefficient(t2: torch.Tensor) -> torch.Tensor:
    """``c`` with ``J_r^-1(phi) = I + phi^/2 + c phi^2`` (and ``J_l^-1 = I - phi^/2 + c phi^2``).

    ``c = 1/theta^2 - cot(theta/2) / (2 theta)``, finite up to and including ``theta = pi``.
    """
    small, theta = _theta(t2)
    half = 0.5 * theta
    closed = 1 / (theta * theta) - torch.cos(half) / (2 * theta * torch.sin(half))
    return _series(small, t2, closed, JR_INV_SERIES)


def _eye_hat(e: torch.Tensor, v: torch.Tensor, dim: int) -> torch.Tensor:
    """``e I + hat(v)`` in one stack, for ``e`` of the batch shape and ``v`` 3-vectors."""
    x, y, z = v.unbind(dim)
    matrix: torch.Tensor = torch.stack([e, -z, y, z, e, -x, -y, x, e], dim).unflatten(  # type: ignore[no-untyped-call]
        dim, (3, 3)
    )
    return matrix


def hat(v: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Skew matrix ``(..., 3) -> (..., 3, 3)`` with ``hat(a) b = a x b``."""
    return _eye_hat(torch.zeros_like(v.select(dim, 0)), v, dim)


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Component-first matrix product ``(i, k, ...) x (k, j, ...) -> (i, j, ...)``."""
    out = a[:, 0, None] * b[None, 0]
    for k in range(1, a.shape[1]):
        out = torch.addcmul(out, a[:, k, None], b[None, k])
    return out


def mt(a: torch.Tensor) -> torch.Tensor:
    """Transpose of a component-first matrix ``(i, j, ...)``."""
    return a.transpose(0, 1)


def so3_log(q: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Unit quaternion ``(..., 4)`` (xyzw) to its rotation vector, ``|phi| <= pi``."""
    return 2.0 * quaternion_log(q, dim)


class So3Coefficients(NamedTuple):
    """The angle functions the Jacobians need, computed once per rotation vector ``phi``.

    ``t2 = theta^2``; ``cj`` with ``J_r^-1 = I + phi^/2 + cj phi^2``; ``c1, c2, c3`` the three
    coefficients of ``Q`` (Barfoot). All have the batch shape (no component axis, so they
    serve either layout) and are even in ``phi``, so they serve ``-phi`` too.
    """

    t2: torch.Tensor
    cj: torch.Tensor
    c1: torch.Tensor
    c2: torch.Tensor
    c3: torch.Tensor

    def to(self, dtype: torch.dtype) -> So3Coefficients:
        return So3Coefficients(*(x.to(dtype) for x in self))


def so3_coefficients(phi: torch.Tensor, dim: int = -1) -> So3Coefficients:
    """:class:`So3Coefficients` of rotation vectors ``phi``."""
    t2 = (phi * phi).sum(dim)
    small, theta = _theta(t2)
    sin, cos = torch.sin(theta), torch.cos(theta)
    s2 = theta * theta
    s4 = s2 * s2
    c1 = _series(small, t2, (theta - sin) / (theta * s2), THETA_MINUS_SIN_SERIES)
    c2 = _series(small, t2, (0.5 * s2 + cos - 1) / s4, Q2_SERIES)
    c3 = _series(small, t2, (2 * theta - 3 * sin + theta * cos) / (2 * s4 * theta), Q3_SERIES)
    return So3Coefficients(t2, _jinv_coefficient(t2), c1, c2, c3)


def se3_exp(xi: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Tangent ``[rho, phi]`` ``(..., 6)`` to pose storage ``(..., 7)``.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry.lie import se3_exp
        >>> xi = torch.tensor([1.0, 0, 0, 0, 0, math.pi / 2], dtype=torch.float64)
        >>> [round(v, 4) for v in se3_exp(xi).tolist()]  # a quarter turn about z along an arc
        [0.6366, 0.6366, 0.0, 0.0, 0.0, 0.7071, 0.7071]
    """
    if dim != 0:
        return _back(se3_exp(_first(xi, dim), 0), dim)
    rho, phi = xi[:3], xi[3:]
    t2 = (phi * phi).sum(0)
    small, theta = _theta(t2)
    a = _series(small, t2, (1 - torch.cos(theta)) / (theta * theta), ONE_MINUS_COS_SERIES)
    b = _series(small, t2, (theta - torch.sin(theta)) / theta**3, THETA_MINUS_SIN_SERIES)
    pr = cross(phi, rho, 0)
    t = rho + a * pr + b * cross(phi, pr, 0)
    return torch.cat([t, quaternion_exp(0.5 * phi, 0)])


def se3_log_tq(
    t: torch.Tensor, q: torch.Tensor, dim: int = -1
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(rho, phi)`` of :func:`se3_log` for the pose with translation ``t`` and quaternion ``q``."""
    if dim != 0:
        rho, phi = se3_log_tq(_first(t, dim), _first(q, dim), 0)
        return _back(rho, dim), _back(phi, dim)
    phi = so3_log(q, 0)
    c = _jinv_coefficient((phi * phi).sum(0))
    pt = cross(phi, t, 0)
    return t - 0.5 * pt + c * cross(phi, pt, 0), phi


def se3_log(T: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Pose storage ``(..., 7)`` to tangent ``[rho, phi]`` ``(..., 6)``, ``|phi| <= pi``.

    Examples:
        >>> import torch
        >>> from geoloc.geometry.lie import se3_exp, se3_log
        >>> xi = torch.tensor([0.3, -0.2, 0.1, 0.4, 0.5, -0.6], dtype=torch.float64)
        >>> bool(torch.allclose(se3_log(se3_exp(xi)), xi, atol=1e-12))
        True
    """
    rho, phi = se3_log_tq(T.narrow(dim, 0, 3), T.narrow(dim, 3, 4), dim)
    return torch.cat([rho, phi], dim)


def se3_compose(a: torch.Tensor, b: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``a b`` for pose storage tensors (apply ``b`` first, then ``a``)."""
    qa = a.narrow(dim, 3, 4)
    t = a.narrow(dim, 0, 3) + quaternion_rotate(qa, b.narrow(dim, 0, 3), dim)
    return torch.cat([t, quaternion_multiply(qa, b.narrow(dim, 3, 4), dim)], dim)


def se3_inverse(a: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``a^-1`` for pose storage tensors: ``(-R^T t, q^*)``."""
    qi = quaternion_conjugate(a.narrow(dim, 3, 4), dim)
    return torch.cat([-quaternion_rotate(qi, a.narrow(dim, 0, 3), dim), qi], dim)


def retract(T: torch.Tensor, delta: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``T Exp(delta)``: the right retraction used by PoseGraph (and GTSAM's ``Pose3::retract``).

    Examples:
        >>> import torch
        >>> from geoloc.geometry.lie import retract
        >>> T = torch.tensor([1.0, 2, 3, 0, 0, 0, 1], dtype=torch.float64)
        >>> retract(T, torch.tensor([0.5, 0, 0, 0, 0, 0], dtype=torch.float64)).tolist()
        [1.5, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]
    """
    return se3_compose(T, se3_exp(delta, dim), dim)


def so3_right_jacobian_inverse(
    phi: torch.Tensor, coef: So3Coefficients | None = None, dim: int = -1
) -> torch.Tensor:
    """``J_r^-1(phi) = I + phi^/2 + c phi^2`` ``(..., 3, 3)``:
    ``Log(Exp(phi) Exp(d)) = phi + J_r^-1(phi) d + O(d^2)``."""
    if dim != 0:
        return _matrix_back(so3_right_jacobian_inverse(_first(phi, dim), coef, 0), dim)
    coef = so3_coefficients(phi, 0) if coef is None else coef
    base = _eye_hat(1 - coef.cj * coef.t2, 0.5 * phi, 0)
    return torch.addcmul(base, phi[:, None], (coef.cj * phi)[None])


def _q_parts(
    rho: torch.Tensor, phi: torch.Tensor, coef: So3Coefficients
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``Q(rho, phi) = skew^ + c1 (rho phi^T + phi rho^T) - 2 c3 d phi phi^T + e I``.

    From ``d = phi . rho`` and the identities ``phi^ rho^ = rho phi^T - d I``,
    ``phi^ rho^ phi^ = -d phi^`` and ``u v^T - v u^T = (v x u)^`` applied to Barfoot's
    ``Q = rho^/2 + c1 (phi^rho^ + rho^phi^ + phi^rho^phi^) + c2 (phi^phi^rho^ + rho^phi^phi^
    - 3 phi^rho^phi^) + c3 (phi^rho^phi^phi^ + phi^phi^rho^phi^)``. Returns ``d, skew, e``.
    Component-first.
    """
    d = (phi * rho).sum(0)
    skew = 0.5 * rho + coef.c2 * cross(phi, cross(phi, rho, 0), 0) + (coef.c2 - coef.c1) * d * phi
    e = 2 * d * (coef.c3 * coef.t2 - coef.c1)
    return d, skew, e


def _q_matrix(rho: torch.Tensor, phi: torch.Tensor, coef: So3Coefficients) -> torch.Tensor:
    d, skew, e = _q_parts(rho, phi, coef)
    # c1 (rho phi^T + phi rho^T) - 2 c3 d phi phi^T = u phi^T + phi (u + v)^T.
    u = coef.c1 * rho
    v = (-2 * coef.c3 * d) * phi
    out = torch.addcmul(_eye_hat(e, skew, 0), u[:, None], phi[None])
    return torch.addcmul(out, phi[:, None], (u + v)[None])


def se3_right_jacobian_inverse_blocks(
    rho: torch.Tensor, phi: torch.Tensor, coef: So3Coefficients | None = None, dim: int = -1
) -> tuple[torch.Tensor, torch.Tensor]:
    """``J_r^-1([rho, phi]) = [[K, L], [0, K]]``: returns ``K`` and ``L``, each ``(..., 3, 3)``.

    ``J_r(xi) = J_l(-xi)``, whose blocks are ``J_r(phi)`` and ``Q(-rho, -phi)``, so
    ``L = -K Q(-rho, -phi) K``.
    """
    if dim != 0:
        K, L = se3_right_jacobian_inverse_blocks(_first(rho, dim), _first(phi, dim), coef, 0)
        return _matrix_back(K, dim), _matrix_back(L, dim)
    coef = so3_coefficients(phi, 0) if coef is None else coef
    K = so3_right_jacobian_inverse(phi, coef, 0)
    return K, -mm(mm(K, _q_matrix(-rho, -phi, coef)), K)


def se3_right_jacobian_inverse(xi: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``J_r^-1(xi)`` ``(..., 6, 6)`` in ``[rho, phi]`` order.

    ``Log(Exp(xi) Exp(delta)) = xi + J_r^-1(xi) delta + O(|delta|^2)``; the blocks of
    :func:`se3_right_jacobian_inverse_blocks`.
    """
    if dim != 0:
        return _matrix_back(se3_right_jacobian_inverse(_first(xi, dim), 0), dim)
    K, L = se3_right_jacobian_inverse_blocks(xi[:3], xi[3:], None, 0)
    return torch.cat([torch.cat([K, L], 1), torch.cat([torch.zeros_like(K), K], 1)])


def so3_right_jacobian_inverse_t(
    phi: torch.Tensor, v: torch.Tensor, coef: So3Coefficients | None = None, dim: int = -1
) -> torch.Tensor:
    """``J_r^-1(phi)^T v`` without forming the matrix: ``(1 - c t^2) v - phi x v / 2 + c phi (phi . v)``."""
    if dim != 0:
        return _back(so3_right_jacobian_inverse_t(_first(phi, dim), _first(v, dim), coef, 0), dim)
    coef = so3_coefficients(phi, 0) if coef is None else coef
    cj = coef.cj
    return (1 - cj * coef.t2) * v - 0.5 * cross(phi, v, 0) + cj * (phi * v).sum(0) * phi


def se3_right_jacobian_inverse_t(
    rho: torch.Tensor,
    phi: torch.Tensor,
    u: torch.Tensor,
    coef: So3Coefficients | None = None,
    dim: int = -1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``J_r^-1([rho, phi])^T u`` for 6-vectors ``u``, as its two halves, without matrices.

    With ``J_r^-1 = [[K, L], [0, K]]`` and ``L = -K Q K`` the result is
    ``(K^T u_t, K^T (u_r - Q^T K^T u_t))``, ``Q = Q(-rho, -phi)``.
    """
    if dim != 0:
        top, bottom = se3_right_jacobian_inverse_t(
            _first(rho, dim), _first(phi, dim), _first(u, dim), coef, 0
        )
        return _back(top, dim), _back(bottom, dim)
    coef = so3_coefficients(phi, 0) if coef is None else coef
    kt = so3_right_jacobian_inverse_t(phi, u[:3], coef, 0)
    rho_m, phi_m = -rho, -phi
    d, skew, e = _q_parts(rho_m, phi_m, coef)
    pk = (phi_m * kt).sum(0)
    qt = (
        -cross(skew, kt, 0)
        + coef.c1 * (phi_m * (rho_m * kt).sum(0) + rho_m * pk)
        - 2 * coef.c3 * d * pk * phi_m
        + e * kt
    )
    return kt, so3_right_jacobian_inverse_t(phi, u[3:] - qt, coef, 0)


def se3_adjoint(T: torch.Tensor) -> torch.Tensor:
    """``Ad_T`` ``(..., 6, 6)`` in ``[rho, phi]`` order: ``[[R, t^ R], [0, R]]``."""
    R = quaternion_to_matrix(T[..., 3:])
    top = torch.cat([R, hat(T[..., :3]) @ R], dim=-1)
    bottom = torch.cat([torch.zeros_like(R), R], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def tangent_to_gtsam(xi: torch.Tensor) -> torch.Tensor:
    """``[rho, phi]`` (geoloc, pypose) to ``[phi, rho]`` (GTSAM ``Pose3``)."""
    return torch.cat([xi[..., 3:], xi[..., :3]], dim=-1)


def tangent_from_gtsam(xi: torch.Tensor) -> torch.Tensor:
    """``[phi, rho]`` (GTSAM ``Pose3``) to ``[rho, phi]`` (geoloc, pypose)."""
    return torch.cat([xi[..., 3:], xi[..., :3]], dim=-1)
