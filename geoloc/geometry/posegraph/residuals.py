"""The two residual models of the torch backend, with analytic Jacobians.

``"se3"``: ``r = Log(Z^-1 A^-1 C)``, ``dr/dC = J_r^-1(r)``, ``dr/dA = -J_r^-1(r) Ad(C^-1 A)``.
``"paper"``: ``r = v(C) - v(A Z)``, ``dv(C) = diag(R_C, J_r^-1(2 log q_C) / 2)``,
``dv(A Z)/d delta_A = [[R_A, -R_A t_Z^], [0, J_r^-1(2 log q_AZ) R_Z^T / 2]]``.

A linearization carries the exact gradient ``J^T u`` of every factor (``u = w r`` for
``"se3"``, ``w rho'(r)`` for ``"paper"``; applied as vector operations, never as matrices)
and two per-residual weights: ``curv`` (``H = J^T diag(curv) J``) and ``damp`` (LM damps with
``diag(J^T diag(damp) J)``). ``"se3"``: both ``w`` (Gauss-Newton). ``"paper"``: ``curv = w
rho''(r)`` (Newton on the kernel), ``damp = w rho'(r) / r`` (the IRLS weights, so that a
strongly damped step is a safe IRLS-like step where the kernel is flat). A robust kernel on
the priors (:mod:`.robust`) multiplies the priors' weights by its ``omega`` (IRLS).

Which function to use: :func:`evaluate` (cost) then :func:`linearize_at` (gradient and
Jacobians at that estimate).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from geoloc.geometry.lie import (
    hat,
    mm,
    mt,
    se3_compose,
    se3_inverse,
    se3_log_tq,
    se3_right_jacobian_inverse_blocks,
    se3_right_jacobian_inverse_t,
    so3_coefficients,
    so3_log,
    so3_right_jacobian_inverse,
    so3_right_jacobian_inverse_t,
)
from geoloc.geometry.posegraph.robust import prior_kernel
from geoloc.geometry.quaternion import (
    cross,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_rotate,
    quaternion_to_matrix,
)

__all__ = [
    "Evaluation",
    "Jacobian",
    "Linearization",
    "PaperParts",
    "Se3Parts",
    "endpoints",
    "evaluate",
    "linearize_at",
    "paper_residual",
    "se3_residual",
]


class Jacobian(NamedTuple):
    """``[[K1, L], [0, K2]]`` with 3x3 blocks ``(3, 3, F, B)``; ``L`` may be ``None`` (zero)."""

    K1: torch.Tensor
    L: torch.Tensor | None
    K2: torch.Tensor


class Linearization(NamedTuple):
    """One estimate's cost and gradient (problem dtype) and Jacobians (step dtype)."""

    cost: torch.Tensor  # (B,)
    grad_c: torch.Tensor  # (6, F, B): J_c^T grad weights, each factor's gradient on its C node
    grad_a: torch.Tensor  # (6, E, B): the same on each edge's A node
    curv: torch.Tensor  # (6, F, B), or (6, F, 1) when it does not depend on the estimate
    damp: torch.Tensor | None  # (6, F, B) or None: same as curv
    jac_c: Jacobian  # F factors
    jac_a: Jacobian  # E edges


def endpoints(X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``A`` ``(7, N-1, B)`` of the edges and ``C`` ``(7, F, B)`` of every factor."""
    return X[:, :-1], torch.cat([X, X[:, 1:]], dim=1)


def se3_residual(
    Z_inv: torch.Tensor, A_edges: torch.Tensor, C: torch.Tensor, N: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``r = Log(Z^-1 A^-1 C)`` of every factor (``A = I`` for the priors) and ``t_C - t_A``.

    ``Z^-1 A^-1 C = ((R_A R_Z)^T R_C, (R_A R_Z)^T (t_C - t_A) + t_{Z^-1})``: one rotation of
    the translation difference and one quaternion product per factor, the edges' extra
    ``q_Z^-1 q_A^-1`` computed only for the edges.
    """
    q_edges = quaternion_multiply(Z_inv[3:, N:], quaternion_conjugate(A_edges[3:], 0), 0)
    q = torch.cat([Z_inv[3:, :N], q_edges], dim=1)  # (q_A q_Z)^-1
    d = torch.cat([C[:3, :N], C[:3, N:] - A_edges[:3]], dim=1)
    rho, phi = se3_log_tq(
        quaternion_rotate(q, d, 0) + Z_inv[:3], quaternion_multiply(q, C[3:], 0), 0
    )
    return rho, phi, d


def paper_residual(
    Z: torch.Tensor, A_edges: torch.Tensor, C: torch.Tensor, N: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``r = v(C) - v(A Z)`` of every factor (``A = I`` for the priors), ``phi_C``, ``phi_AZ``."""
    AZ = torch.cat([Z[:, :N], se3_compose(A_edges, Z[:, N:], 0)], dim=1)
    phi_c = so3_log(C[3:], 0)
    phi_az = so3_log(AZ[3:], 0)
    r = torch.cat([C[:3] - AZ[:3], 0.5 * (phi_c - phi_az)])
    return r, phi_c, phi_az


def _charbonnier(r: torch.Tensor, c: float) -> tuple[torch.Tensor, torch.Tensor]:
    root = torch.sqrt(r * r + c * c)
    return root - c, root


class Se3Parts(NamedTuple):
    """What the ``"se3"`` linearization reuses from the evaluation."""

    N: int
    rho: torch.Tensor
    phi: torch.Tensor
    A_edges: torch.Tensor
    C: torch.Tensor
    d: torch.Tensor  # t_C - t_A
    wr: torch.Tensor  # w_lin r
    w_lin: torch.Tensor  # the weights, times the robust kernel's omega on the priors


class PaperParts(NamedTuple):
    """What the ``"paper"`` linearization reuses from the evaluation."""

    N: int
    r: torch.Tensor
    root: torch.Tensor  # sqrt(r^2 + c^2)
    phi_c: torch.Tensor
    phi_az: torch.Tensor
    A_edges: torch.Tensor
    C: torch.Tensor
    w_lin: torch.Tensor  # the weights, times the robust kernel's omega on the priors


class Evaluation(NamedTuple):
    """The cost at one estimate and what :func:`linearize_at` reuses from computing it."""

    cost: torch.Tensor  # (B,)
    parts: Se3Parts | PaperParts


def _robust_priors(
    model: str, robust: tuple[str, float], w: torch.Tensor, terms: torch.Tensor, N: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The priors' robust cost ``(B,)`` and the weights ``w_lin`` ``(6, F, B)`` (``terms``:
    the plain terms' components ``(6, F, B)``, ``w r^2`` or ``w kappa(r)``)."""
    prior_cost, omega = prior_kernel(model, *robust, terms[:, :N].sum(0))
    w_lin = torch.cat([w[:, :N] * omega, w[:, N:].expand(-1, -1, terms.shape[2])], dim=1)
    return prior_cost.sum(0), w_lin


def evaluate(
    model: str,
    X: torch.Tensor,
    Z: torch.Tensor,
    w: torch.Tensor,
    smoothing: float,
    Z_inv: torch.Tensor | None = None,
    robust: tuple[str, float] | None = None,
) -> Evaluation:
    """The objective ``(B,)`` at node poses ``X`` ``(7, N, B)`` (``Z_inv``: ``Z^-1`` if known).

    ``robust``: ``(kind, k)`` of :func:`.robust.prior_kernel` for the priors, or ``None``.
    """
    N = X.shape[1]
    A_edges, C = endpoints(X)
    if model == "se3":
        rho, phi, d = se3_residual(se3_inverse(Z, 0) if Z_inv is None else Z_inv, A_edges, C, N)
        r = torch.cat([rho, phi])
        terms = w * r * r
        if robust is None:
            w_lin = w
            cost = 0.5 * terms.sum((0, 1))
        else:
            cost, w_lin = _robust_priors(model, robust, w, terms, N)
            cost = cost + 0.5 * terms[:, N:].sum((0, 1))
        return Evaluation(cost, Se3Parts(N, rho, phi, A_edges, C, d, w_lin * r, w_lin))
    r, phi_c, phi_az = paper_residual(Z, A_edges, C, N)
    kernel, root = _charbonnier(r, smoothing)
    terms = w * kernel
    if robust is None:
        w_lin = w
        cost = terms.sum((0, 1))
    else:
        cost, w_lin = _robust_priors(model, robust, w, terms, N)
        cost = cost + terms[:, N:].sum((0, 1))
    return Evaluation(cost, PaperParts(N, r, root, phi_c, phi_az, A_edges, C, w_lin))


def linearize_at(
    ev: Evaluation, Z: torch.Tensor, smoothing: float, step_dtype: torch.dtype
) -> Linearization:
    """Gradient, weights and Jacobians at an evaluated estimate.

    Cost and gradient are in the problem's dtype, the gradient computed without forming any
    matrix (``J^T u`` applied as vector operations), so the stationary point is exact; the
    Jacobian blocks, which only shape the step, are built in ``step_dtype``.
    """
    sd = step_dtype
    if isinstance(ev.parts, Se3Parts):
        N, rho, phi, A_edges, C, d, wr, w = ev.parts
        coef = so3_coefficients(phi, 0)
        p, q = se3_right_jacobian_inverse_t(rho, phi, wr, coef, 0)
        # S = C^-1 A: Ad(S) moves a perturbation of A onto C.
        qc_inv = quaternion_conjugate(C[3:, N:], 0)
        S = torch.cat(
            [-quaternion_rotate(qc_inv, d[:, N:], 0), quaternion_multiply(qc_inv, A_edges[3:], 0)]
        )
        qs_inv = quaternion_conjugate(S[3:], 0)
        pe, qe = p[:, N:], q[:, N:]
        grad_a = -torch.cat(
            [
                quaternion_rotate(qs_inv, pe, 0),
                quaternion_rotate(qs_inv, qe - cross(S[:3], pe, 0), 0),
            ]
        )
        K, L = se3_right_jacobian_inverse_blocks(rho.to(sd), phi.to(sd), coef.to(sd), 0)
        S = S.to(sd)
        R_S = quaternion_to_matrix(S[3:], 0)
        Ke, Le = K[:, :, N:], L[:, :, N:]
        KR = mm(Ke, R_S)
        La = -mm(mm(Ke, hat(S[:3], 0)) + Le, R_S)
        jc, ja = Jacobian(K, L, K), Jacobian(-KR, La, -KR)
        return Linearization(ev.cost, torch.cat([p, q]), grad_a, w.to(sd), None, jc, ja)
    N, r, root, phi_c, phi_az, A_edges, C, w = ev.parts
    u = w * r / root
    ut, ur = u[:3], u[3:]
    coef_c = so3_coefficients(phi_c, 0)
    coef_az = so3_coefficients(phi_az[:, N:], 0)
    grad_c = torch.cat(
        [
            quaternion_rotate(quaternion_conjugate(C[3:], 0), ut, 0),
            0.5 * so3_right_jacobian_inverse_t(phi_c, ur, coef_c, 0),
        ]
    )
    rat = quaternion_rotate(quaternion_conjugate(A_edges[3:], 0), ut[:, N:], 0)
    back = quaternion_rotate(
        Z[3:, N:], so3_right_jacobian_inverse_t(phi_az[:, N:], ur[:, N:], coef_az, 0), 0
    )
    grad_a = -torch.cat([rat, cross(Z[:3, N:], rat, 0) + 0.5 * back])
    C32, A32, Z32 = C.to(sd), A_edges.to(sd), Z[:, N:].to(sd)
    jc = Jacobian(
        quaternion_to_matrix(C32[3:], 0),
        None,
        0.5 * so3_right_jacobian_inverse(phi_c.to(sd), coef_c.to(sd), 0),
    )
    R_A = quaternion_to_matrix(A32[3:], 0)
    R_Z = quaternion_to_matrix(Z32[3:], 0)
    half_az = 0.5 * so3_right_jacobian_inverse(phi_az[:, N:].to(sd), coef_az.to(sd), 0)
    ja = Jacobian(-R_A, mm(R_A, hat(Z32[:3], 0)), -mm(half_az, mt(R_Z)))
    root32 = root.to(sd)
    w32 = w.to(sd)
    curv = w32 * (smoothing * smoothing) / (root32 * root32 * root32)
    return Linearization(ev.cost, grad_c, grad_a, curv, w32 / root32, jc, ja)
