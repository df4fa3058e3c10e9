"""The two residual models of the torch backend, with the analytic Jacobians of
docs/posegraph.md ("Parameterization, retraction, Jacobians").

A linearization carries the exact gradient ``J^T u`` of every factor (``u = w r`` for
``"se3"``, ``w rho'(r)`` for ``"paper"``), applied as vector operations, and two weights per
residual: ``curv`` (``H = J^T diag(curv) J``) and ``damp`` (LM damps with ``diag(J^T
diag(damp) J)``). ``"se3"``: both ``w`` (Gauss-Newton). ``"paper"``: ``curv = w rho''(r)``
(Newton on the kernel), ``damp = w rho'(r) / r`` (the IRLS weights). A robust kernel
(:mod:`.robust`) multiplies the priors' weights by its ``omega``.

Which function to use: :func:`evaluate` (cost) then :func:`linearize_at` (gradient and
Jacobians at that estimate).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from geoloc.geometry import lie
from geoloc.geometry import quaternion as qt
from geoloc.geometry.posegraph.robust import prior_kernel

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
    """One estimate's gradient (problem dtype) and Jacobians (step dtype)."""

    grad_c: torch.Tensor  # (6, F, B): J_c^T grad weights, each factor's gradient on its C node
    grad_a: torch.Tensor  # (6, E, B): the same on each edge's A node
    curv: torch.Tensor  # (6, F, B), or (6, F, 1) when it does not depend on the estimate
    damp: torch.Tensor | None  # (6, F, B) or None: same as curv
    jac_c: Jacobian  # F factors
    jac_a: Jacobian  # E edges


def endpoints(X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``A`` ``(7, N-1, B)`` of the edges and ``C`` ``(7, F, B)`` of every factor.

    Gathered by index, not sliced: a node's gradient is then summed in the same order as in
    earlier versions (``C``'s two parts first), which keeps the gradients bit for bit.
    """
    N = X.shape[1]
    a = torch.arange(N - 1, device=X.device)
    return X[:, a], X[:, torch.cat([torch.arange(N, device=X.device), a + 1])]


def se3_residual(
    Z_inv: torch.Tensor, A_edges: torch.Tensor, C: torch.Tensor, N: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``r = Log(Z^-1 A^-1 C)`` of every factor (``A = I`` for the priors) and ``t_C - t_A``.

    ``Z^-1 A^-1 C = ((R_A R_Z)^T R_C, (R_A R_Z)^T (t_C - t_A) + t_{Z^-1})``: one rotation of
    the translation difference and one quaternion product per factor, the edges' extra
    ``q_Z^-1 q_A^-1`` computed only for the edges.
    """
    q_edges = qt.quaternion_multiply(Z_inv[3:, N:], qt.quaternion_conjugate(A_edges[3:], 0), 0)
    q = torch.cat([Z_inv[3:, :N], q_edges], dim=1)  # (q_A q_Z)^-1
    d = torch.cat([C[:3, :N], C[:3, N:] - A_edges[:3]], dim=1)
    rho, phi = lie.se3_log_tq(
        qt.quaternion_rotate(q, d, 0) + Z_inv[:3], qt.quaternion_multiply(q, C[3:], 0), 0
    )
    return rho, phi, d


def paper_residual(
    Z: torch.Tensor, A_edges: torch.Tensor, C: torch.Tensor, N: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``r = v(C) - v(A Z)`` of every factor (``A = I`` for the priors), ``phi_C``, ``phi_AZ``."""
    AZ = torch.cat([Z[:, :N], lie.se3_compose(A_edges, Z[:, N:], 0)], dim=1)
    phi_c = lie.so3_log(C[3:], 0)
    phi_az = lie.so3_log(AZ[3:], 0)
    r = torch.cat([C[:3] - AZ[:3], 0.5 * (phi_c - phi_az)])
    return r, phi_c, phi_az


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


def _cost(
    model: str, robust: tuple[str, float] | None, w: torch.Tensor, terms: torch.Tensor, N: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The cost ``(B,)`` from the plain terms ``(6, F, B)`` (``w r^2`` or ``w rho(r)``), and the
    weights ``w_lin`` (``w``, times the robust kernel's ``omega`` on the priors)."""
    half = 0.5 if model == "se3" else None  # the "se3" cost is half the sum of squares
    if robust is None:
        total = terms.sum((0, 1))
        return (total if half is None else half * total), w
    prior_cost, omega = prior_kernel(model, *robust, terms[:, :N].sum(0))
    w_lin = torch.cat([w[:, :N] * omega, w[:, N:].expand(-1, -1, terms.shape[2])], dim=1)
    edges = terms[:, N:].sum((0, 1))
    return prior_cost.sum(0) + (edges if half is None else half * edges), w_lin


def evaluate(
    model: str,
    X: torch.Tensor,
    Z: torch.Tensor,
    w: torch.Tensor,
    smoothing: float,
    Z_inv: torch.Tensor | None = None,
    robust: tuple[str, float] | None = None,
) -> Evaluation:
    """The objective ``(B,)`` at node poses ``X`` ``(7, N, B)`` (``Z_inv``: ``Z^-1`` if known;
    ``robust``: ``(kind, k)`` of :func:`.robust.prior_kernel`, or ``None``)."""
    N = X.shape[1]
    A_edges, C = endpoints(X)
    if model == "se3":
        rho, phi, d = se3_residual(lie.se3_inverse(Z, 0) if Z_inv is None else Z_inv, A_edges, C, N)
        r = torch.cat([rho, phi])
        cost, w_lin = _cost(model, robust, w, w * r * r, N)
        return Evaluation(cost, Se3Parts(N, rho, phi, A_edges, C, d, w_lin * r, w_lin))
    r, phi_c, phi_az = paper_residual(Z, A_edges, C, N)
    root = torch.sqrt(r * r + smoothing * smoothing)
    cost, w_lin = _cost(model, robust, w, w * (root - smoothing), N)
    return Evaluation(cost, PaperParts(N, r, root, phi_c, phi_az, A_edges, C, w_lin))


def linearize_at(
    ev: Evaluation, Z: torch.Tensor, smoothing: float, step_dtype: torch.dtype
) -> Linearization:
    """Gradient (the problem's dtype: the stationary point is exact), weights and Jacobians
    (``step_dtype``: they only shape the step) at an evaluated estimate."""
    sd = step_dtype
    if isinstance(ev.parts, Se3Parts):
        N, rho, phi, A_edges, C, d, wr, w = ev.parts
        coef = lie.so3_coefficients(phi, 0)
        p, q = lie.se3_right_jacobian_inverse_t(rho, phi, wr, coef, 0)
        # S = C^-1 A: Ad(S) moves a perturbation of A onto C.
        qc_inv = qt.quaternion_conjugate(C[3:, N:], 0)
        S = torch.cat(
            [
                -qt.quaternion_rotate(qc_inv, d[:, N:], 0),
                qt.quaternion_multiply(qc_inv, A_edges[3:], 0),
            ]
        )
        qs_inv = qt.quaternion_conjugate(S[3:], 0)
        pe, qe = p[:, N:], q[:, N:]
        grad_a = -torch.cat(
            [
                qt.quaternion_rotate(qs_inv, pe, 0),
                qt.quaternion_rotate(qs_inv, qe - qt.cross(S[:3], pe, 0), 0),
            ]
        )
        K, L = lie.se3_right_jacobian_inverse_blocks(rho.to(sd), phi.to(sd), coef.to(sd), 0)
        S = S.to(sd)
        R_S = qt.quaternion_to_matrix(S[3:], 0)
        Ke, Le = K[:, :, N:], L[:, :, N:]
        KR = lie.mm(Ke, R_S)
        La = -lie.mm(lie.mm(Ke, lie.hat(S[:3], 0)) + Le, R_S)
        jc, ja = Jacobian(K, L, K), Jacobian(-KR, La, -KR)
        return Linearization(torch.cat([p, q]), grad_a, w.to(sd), None, jc, ja)
    N, r, root, phi_c, phi_az, A_edges, C, w = ev.parts
    u = w * r / root
    ut, ur = u[:3], u[3:]
    coef_c = lie.so3_coefficients(phi_c, 0)
    coef_az = lie.so3_coefficients(phi_az[:, N:], 0)
    grad_c = torch.cat(
        [
            qt.quaternion_rotate(qt.quaternion_conjugate(C[3:], 0), ut, 0),
            0.5 * lie.so3_right_jacobian_inverse_t(phi_c, ur, coef_c, 0),
        ]
    )
    rat = qt.quaternion_rotate(qt.quaternion_conjugate(A_edges[3:], 0), ut[:, N:], 0)
    back = qt.quaternion_rotate(
        Z[3:, N:], lie.so3_right_jacobian_inverse_t(phi_az[:, N:], ur[:, N:], coef_az, 0), 0
    )
    grad_a = -torch.cat([rat, qt.cross(Z[:3, N:], rat, 0) + 0.5 * back])
    C32, A32, Z32 = C.to(sd), A_edges.to(sd), Z[:, N:].to(sd)
    jc = Jacobian(
        qt.quaternion_to_matrix(C32[3:], 0),
        None,
        0.5 * lie.so3_right_jacobian_inverse(phi_c.to(sd), coef_c.to(sd), 0),
    )
    R_A = qt.quaternion_to_matrix(A32[3:], 0)
    R_Z = qt.quaternion_to_matrix(Z32[3:], 0)
    half_az = 0.5 * lie.so3_right_jacobian_inverse(phi_az[:, N:].to(sd), coef_az.to(sd), 0)
    ja = Jacobian(-R_A, lie.mm(R_A, lie.hat(Z32[:3], 0)), -lie.mm(half_az, lie.mt(R_Z)))
    root32, w32 = root.to(sd), w.to(sd)
    curv = w32 * (smoothing * smoothing) / (root32 * root32 * root32)
    return Linearization(grad_c, grad_a, curv, w32 / root32, jc, ja)
