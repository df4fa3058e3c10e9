"""SE(3) exponential, logarithm, adjoint and Jacobians in plain torch.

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

Every coefficient that is ``0/0`` at the identity switches to its Taylor series below a
small angle, so values and first derivatives stay exact there (autograd included).

Which function to use:

- tangent vector to pose and back: :func:`se3_exp`, :func:`se3_log`
- move a pose by a tangent step: :func:`retract` (``T Exp(delta)``)
- linearize a residual ``Log(...)``: :func:`se3_right_jacobian_inverse`,
  :func:`so3_right_jacobian_inverse`, :func:`se3_adjoint`
- skew matrices: :func:`hat`
"""

from __future__ import annotations

import torch

from geoloc.geometry.composition import _compose
from geoloc.geometry.quaternion import quaternion_exp, quaternion_log, quaternion_to_matrix

__all__ = [
    "JR_INV_SERIES",
    "ONE_MINUS_COS_SERIES",
    "Q2_SERIES",
    "Q3_SERIES",
    "SERIES_ANGLE",
    "THETA_MINUS_SIN_SERIES",
    "hat",
    "retract",
    "se3_adjoint",
    "se3_exp",
    "se3_log",
    "se3_right_jacobian_inverse",
    "so3_log",
    "so3_right_jacobian_inverse",
    "tangent_from_gtsam",
    "tangent_to_gtsam",
]

# Below this angle (radians) the closed forms lose digits to cancellation; the series used
# instead stop at theta^6 terms, whose remainder is below 1e-14 relative there. The constants
# are public because PoseGraph's compiled kernel evaluates the same series.
SERIES_ANGLE = 0.1


def hat(v: torch.Tensor) -> torch.Tensor:
    """Skew matrix ``(..., 3) -> (..., 3, 3)`` with ``hat(a) b = a x b``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape, 3)


def _angle(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``theta^2``, a mask of small angles, and ``theta`` made safe (1) where small.

    Closed forms must use the safe ``theta`` only (never ``theta^2`` itself), so that the
    branch ``torch.where`` discards has finite values and finite gradients.
    """
    t2 = (phi * phi).sum(-1)
    small = t2 < SERIES_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    return t2, small, theta


# Taylor coefficients, in powers of theta^2, of the angle functions that are 0/0 at theta = 0:
# (1 - cos) / theta^2, (theta - sin) / theta^3, (theta^2 / 2 + cos - 1) / theta^4,
# (2 theta - 3 sin + theta cos) / (2 theta^5) and 1 / theta^2 - cot(theta / 2) / (2 theta).
ONE_MINUS_COS_SERIES = (1 / 2, -1 / 24, 1 / 720, -1 / 40320)
THETA_MINUS_SIN_SERIES = (1 / 6, -1 / 120, 1 / 5040, -1 / 362880)
Q2_SERIES = (1 / 24, -1 / 720, 1 / 40320, -1 / 3628800)
Q3_SERIES = (1 / 120, -1 / 2520, 1 / 120960, -1 / 9979200)
JR_INV_SERIES = (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600)


def _series(
    small: torch.Tensor, t2: torch.Tensor, closed: torch.Tensor, c: tuple[float, ...]
) -> torch.Tensor:
    return torch.where(small, c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3])), closed)


def so3_log(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(..., 4)`` (xyzw) to its rotation vector, ``|phi| <= pi``."""
    return 2.0 * quaternion_log(q)


def _jl_coefficients(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``a, b`` with ``J_l(phi) = I + a phi^ + b phi^2``."""
    t2, small, theta = _angle(phi)
    a = _series(small, t2, (1 - torch.cos(theta)) / (theta * theta), ONE_MINUS_COS_SERIES)
    b = _series(small, t2, (theta - torch.sin(theta)) / theta**3, THETA_MINUS_SIN_SERIES)
    return a, b


def _jinv_coefficient(phi: torch.Tensor) -> torch.Tensor:
    """``c`` with ``J_r^-1(phi) = I + phi^/2 + c phi^2`` (and ``J_l^-1 = I - phi^/2 + c phi^2``).

    ``c = 1/theta^2 - cot(theta/2) / (2 theta)``, finite up to and including ``theta = pi``.
    """
    t2, small, theta = _angle(phi)
    half = 0.5 * theta
    closed = 1 / (theta * theta) - torch.cos(half) / (2 * theta * torch.sin(half))
    return _series(small, t2, closed, JR_INV_SERIES)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(a, b, dim=-1)


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Tangent ``[rho, phi]`` ``(..., 6)`` to pose storage ``(..., 7)``."""
    rho, phi = xi[..., :3], xi[..., 3:]
    a, b = _jl_coefficients(phi)
    pr = _cross(phi, rho)
    t = rho + a[..., None] * pr + b[..., None] * _cross(phi, pr)
    return torch.cat([t, quaternion_exp(0.5 * phi)], dim=-1)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Pose storage ``(..., 7)`` to tangent ``[rho, phi]`` ``(..., 6)``, ``|phi| <= pi``."""
    t = T[..., :3]
    phi = so3_log(T[..., 3:])
    c = _jinv_coefficient(phi)
    pt = _cross(phi, t)
    rho = t - 0.5 * pt + c[..., None] * _cross(phi, pt)
    return torch.cat([rho, phi], dim=-1)


def retract(T: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """``T Exp(delta)``: the right retraction used by PoseGraph (and GTSAM's ``Pose3::retract``)."""
    return _compose(T, se3_exp(delta))


def so3_right_jacobian_inverse(phi: torch.Tensor) -> torch.Tensor:
    """``J_r^-1(phi)`` ``(..., 3, 3)``: ``Log(Exp(phi) Exp(d)) = phi + J_r^-1(phi) d + O(d^2)``."""
    c = _jinv_coefficient(phi)
    h = hat(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye + 0.5 * h + c[..., None, None] * (h @ h)


def _q_matrix(rho: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
    """The off-diagonal block ``Q(rho, phi)`` of the SE(3) left Jacobian (Barfoot's notation)."""
    t2, small, theta = _angle(phi)
    sin, cos = torch.sin(theta), torch.cos(theta)
    s2 = theta * theta
    s4 = s2 * s2
    c1 = _series(small, t2, (theta - sin) / (theta * s2), THETA_MINUS_SIN_SERIES)
    c2 = _series(small, t2, (0.5 * s2 + cos - 1) / s4, Q2_SERIES)
    c3 = _series(small, t2, (2 * theta - 3 * sin + theta * cos) / (2 * s4 * theta), Q3_SERIES)
    P, R = hat(phi), hat(rho)
    PR, RP = P @ R, R @ P
    PRP = PR @ P
    return (
        0.5 * R
        + c1[..., None, None] * (PR + RP + PRP)
        + c2[..., None, None] * (P @ PR + RP @ P - 3 * PRP)
        + c3[..., None, None] * (PRP @ P + P @ PRP)
    )


def se3_right_jacobian_inverse(xi: torch.Tensor) -> torch.Tensor:
    """``J_r^-1(xi)`` ``(..., 6, 6)`` in ``[rho, phi]`` order.

    ``Log(Exp(xi) Exp(delta)) = xi + J_r^-1(xi) delta + O(|delta|^2)``. Uses
    ``J_r(xi) = J_l(-xi) = [[J_r(phi), Q(-rho, -phi)], [0, J_r(phi)]]`` and inverts the blocks.
    """
    rho, phi = xi[..., :3], xi[..., 3:]
    jinv = so3_right_jacobian_inverse(phi)
    top_right = -jinv @ _q_matrix(-rho, -phi) @ jinv
    zero = torch.zeros_like(jinv)
    top = torch.cat([jinv, top_right], dim=-1)
    bottom = torch.cat([zero, jinv], dim=-1)
    return torch.cat([top, bottom], dim=-2)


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
