"""The two residual models of :class:`~geoloc.geometry.PoseGraph`, with analytic Jacobians.

Every factor ``f`` compares a measured pose ``Z_f`` with the poses ``A_f`` and ``C_f`` of its
two nodes; a prior factor is an edge whose ``A`` is the identity (its ``A`` Jacobian is
dropped). The Jacobians are with respect to right perturbations ``X Exp(delta)``,
``delta = [rho, phi]`` (translation first), which is the retraction the solver uses.

- ``"se3"`` (GTSAM's ``PriorFactorPose3`` / ``BetweenFactorPose3``): ``r = Log(Z^-1 A^-1 C)``,
  cost ``0.5 sum w r^2``. ``dr/dC = J_r^-1(r)``, ``dr/dA = -J_r^-1(r) Ad((A^-1 C)^-1)``.
- ``"paper"`` (paper eq. (4) with ``D`` of eq. (7)): ``r = v(C) - v(A Z)`` with
  ``v = [t, log q]``, cost ``sum w rho(r)`` with the Charbonnier kernel
  ``rho(x) = sqrt(x^2 + c^2) - c`` standing in for ``|x|``. ``dv(C)/d delta =
  diag(R_C, J_r^-1(2 log q_C) / 2)``, ``dv(A Z)/d delta_A = diag(R_AZ, J_r^-1(2 log q_AZ) / 2)
  Ad(Z^-1)``. The normal equations use the IRLS weights ``w / sqrt(r^2 + c^2)``, which make
  ``J^T W r`` the exact gradient and ``J^T W J`` a majorizer's curvature.

Which function to use: :func:`linearize` (residuals, cost, and Jacobians) or :func:`factor_cost`
(cost only).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from geoloc.geometry.composition import _compose, _invert
from geoloc.geometry.lie import (
    se3_adjoint,
    se3_log,
    se3_right_jacobian_inverse,
    so3_log,
    so3_right_jacobian_inverse,
)
from geoloc.geometry.quaternion import quaternion_to_matrix

__all__ = ["Linearization", "factor_cost", "linearize"]


class Linearization(NamedTuple):
    """Per-factor quantities at one estimate: ``B`` windows, ``F`` factors, ``E`` edges."""

    cost: torch.Tensor  # (B,)
    weighted_residual: torch.Tensor  # (B, F, 6): W r, so that g = J^T W r
    weights: torch.Tensor  # (B, F, 6): diagonal of W
    jac_c: torch.Tensor  # (B, F, 6, 6)
    jac_a: torch.Tensor  # (B, E, 6, 6)


def _endpoints(X: torch.Tensor, a_index: torch.Tensor, c_index: torch.Tensor, num_priors: int):
    """``A`` and ``C`` poses ``(B, F, 7)`` of every factor (``A`` = identity for priors)."""
    B = X.shape[0]
    identity = torch.zeros(B, num_priors, 7, dtype=X.dtype, device=X.device)
    identity[..., 6] = 1
    A = torch.cat([identity, X[:, a_index]], dim=1)
    C = torch.cat([X, X[:, c_index]], dim=1)
    return A, C


def _logq_vector(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``[t, log q]`` and the rotation vector ``2 log q`` of pose storage."""
    phi = so3_log(T[..., 3:])
    return torch.cat([T[..., :3], 0.5 * phi], dim=-1), phi


def _residual(model: str, Z: torch.Tensor, A: torch.Tensor, C: torch.Tensor):
    if model == "se3":
        AinvC = _compose(_invert(A), C)
        return se3_log(_compose(_invert(Z), AinvC)), AinvC
    AZ = _compose(A, Z)
    vc, phic = _logq_vector(C)
    va, phia = _logq_vector(AZ)
    return vc - va, (AZ, phic, phia)


def _kernel(model: str, r: torch.Tensor, w: torch.Tensor, smoothing: float):
    """Per-window cost and the IRLS weights."""
    if model == "se3":
        return 0.5 * (w * r * r).sum((-1, -2)), w.expand_as(r)
    root = torch.sqrt(r * r + smoothing * smoothing)
    return (w * (root - smoothing)).sum((-1, -2)), w / root


def factor_cost(
    model: str,
    X: torch.Tensor,
    Z: torch.Tensor,
    w: torch.Tensor,
    a_index: torch.Tensor,
    c_index: torch.Tensor,
    smoothing: float,
) -> torch.Tensor:
    """The objective ``(B,)`` at node poses ``X`` ``(B, N, 7)``."""
    A, C = _endpoints(X, a_index, c_index, X.shape[1])
    r, _ = _residual(model, Z, A, C)
    return _kernel(model, r, w, smoothing)[0]


def _block_diag(top: torch.Tensor, bottom: torch.Tensor) -> torch.Tensor:
    zero = torch.zeros_like(top)
    return torch.cat([torch.cat([top, zero], dim=-1), torch.cat([zero, bottom], dim=-1)], dim=-2)


def linearize(
    model: str,
    X: torch.Tensor,
    Z: torch.Tensor,
    w: torch.Tensor,
    a_index: torch.Tensor,
    c_index: torch.Tensor,
    smoothing: float,
) -> Linearization:
    """Residuals, cost, IRLS weights and Jacobians at node poses ``X`` ``(B, N, 7)``.

    ``Z`` ``(B, F, 7)`` holds the measurements (priors first, then edges), ``w`` ``(F, 6)``
    the factor weights, ``a_index`` / ``c_index`` ``(E,)`` the edges' nodes.
    """
    N = X.shape[1]
    A, C = _endpoints(X, a_index, c_index, N)
    r, aux = _residual(model, Z, A, C)
    cost, weights = _kernel(model, r, w, smoothing)
    if model == "se3":
        jac_c = se3_right_jacobian_inverse(r)
        edge_rel = aux[:, N:]
        jac_a = -jac_c[:, N:] @ se3_adjoint(_invert(edge_rel))
    else:
        AZ, phic, phia = aux
        half = 0.5 * so3_right_jacobian_inverse(torch.cat([phic, phia[:, N:]], dim=1))
        rot = quaternion_to_matrix(torch.cat([C[..., 3:], AZ[:, N:, 3:]], dim=1))
        F = C.shape[1]
        blocks = _block_diag(rot, half)
        jac_c = blocks[:, :F]
        jac_a = -blocks[:, F:] @ se3_adjoint(_invert(Z[:, N:]))
    return Linearization(cost, weights * r, weights, jac_c, jac_a)
