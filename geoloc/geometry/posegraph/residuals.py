"""The two residual models of :class:`~geoloc.geometry.PoseGraph`, with analytic Jacobians.

Layout (see :mod:`.soa`): node poses ``X`` are ``(7, N, B)``, factor measurements ``Z``
``(7, F, B)``, weights ``(6, F, 1)``; factors are the ``N`` priors (prior ``k`` on node
``k``) followed by the ``E`` edges ``(a_e, c_e)``. A prior is an edge whose first pose ``A`` is
the identity. Jacobians are with respect to right perturbations ``X Exp(delta)``,
``delta = [rho, phi]``, and are kept as their 3x3 blocks ``J = [[K1, L], [0, K2]]`` (every
Jacobian here has this upper block-triangular form; ``L`` is ``None`` where it is zero).

- ``"se3"`` (GTSAM's ``PriorFactorPose3`` / ``BetweenFactorPose3``): ``r = Log(Z^-1 A^-1 C)``,
  cost ``0.5 sum w r^2``. ``dr/dC = J_r^-1(r)``, ``dr/dA = -J_r^-1(r) Ad(C^-1 A)``.
- ``"paper"`` (paper eq. (4), ``D`` of eq. (7)): ``r = v(C) - v(A Z)``, ``v = [t, log q]``,
  cost ``sum w rho(r)`` with the Charbonnier kernel ``rho(x) = sqrt(x^2 + c^2) - c`` for
  ``|x|``. ``dv(C) = diag(R_C, J_r^-1(2 log q_C) / 2)``; ``dv(A Z)/d delta_A =
  [[R_A, -R_A t_Z^], [0, J_r^-1(2 log q_AZ) R_Z^T / 2]]``.

Each linearization carries the exact gradient ``J^T u`` of every factor (``u = w r`` for
``"se3"``, ``w rho'(r)`` for ``"paper"``; applied as vector operations, never as matrices)
and two per-residual weight vectors: ``curv`` (``H = J^T diag(curv) J``) and ``damp``
(Levenberg-Marquardt damps with ``diag(J^T diag(damp) J)``). For ``"se3"`` both are ``w``
(Gauss-Newton). For ``"paper"``, ``curv = w rho''(r)`` (Newton on the kernel) and
``damp = w rho'(r) / r`` (the IRLS weights, a majorizer's curvature, so that strong damping
becomes a safe IRLS-like step where the kernel is flat).

Which function to use: :func:`evaluate` (cost) then :func:`linearize_at` (gradient and
Jacobians at that estimate), or :func:`linearize` for both.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from geoloc.geometry.posegraph import soa

__all__ = [
    "Evaluation",
    "Jacobian",
    "Linearization",
    "evaluate",
    "linearize",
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


def _endpoints(X: torch.Tensor, a_index: torch.Tensor, c_index: torch.Tensor):
    """``A`` ``(7, E, B)`` of the edges and ``C`` ``(7, F, B)`` of every factor."""
    N = X.shape[1]
    c_all = torch.cat([torch.arange(N, device=X.device), c_index])
    return X[:, a_index], X[:, c_all]


def se3_residual(Z_inv, A_edges, C, N):
    """``r = Log(Z^-1 A^-1 C)`` of every factor (``A = I`` for the priors) and ``t_C - t_A``.

    ``Z^-1 A^-1 C = ((R_A R_Z)^T R_C, (R_A R_Z)^T (t_C - t_A) + t_{Z^-1})``: one rotation of
    the translation difference and one quaternion product per factor, the edges' extra
    ``q_Z^-1 q_A^-1`` computed only for the edges.
    """
    q_edges = soa.qmul(Z_inv[3:, N:], soa.conjugate(A_edges[3:]))
    q = torch.cat([Z_inv[3:, :N], q_edges], dim=1)  # (q_A q_Z)^-1
    d = torch.cat([C[:3, :N], C[:3, N:] - A_edges[:3]], dim=1)
    rho, phi = soa.se3_log_tq(soa.qrot(q, d) + Z_inv[:3], soa.qmul(q, C[3:]))
    return rho, phi, d


def paper_residual(Z, A_edges, C, N):
    AZ = torch.cat([Z[:, :N], soa.compose(A_edges, Z[:, N:])], dim=1)
    phi_c = soa.rotation_vector(C[3:])
    phi_az = soa.rotation_vector(AZ[3:])
    r = torch.cat([C[:3] - AZ[:3], 0.5 * (phi_c - phi_az)])
    return r, phi_c, phi_az


def _charbonnier(r: torch.Tensor, c: float) -> tuple[torch.Tensor, torch.Tensor]:
    root = torch.sqrt(r * r + c * c)
    return root - c, root


class Evaluation(NamedTuple):
    """The cost at one estimate and what :func:`linearize_at` reuses from computing it."""

    cost: torch.Tensor  # (B,)
    parts: tuple


def evaluate(model, X, Z, w, a_index, c_index, smoothing, Z_inv=None) -> Evaluation:
    """The objective ``(B,)`` at node poses ``X`` ``(7, N, B)`` (``Z_inv``: ``Z^-1`` if known)."""
    N = X.shape[1]
    A_edges, C = _endpoints(X, a_index, c_index)
    if model == "se3":
        rho, phi, d = se3_residual(soa.invert(Z) if Z_inv is None else Z_inv, A_edges, C, N)
        r = torch.cat([rho, phi])
        wr = w * r
        cost = 0.5 * (wr * r).sum((0, 1))
        return Evaluation(cost, (N, rho, phi, A_edges, C, d, wr))
    r, phi_c, phi_az = paper_residual(Z, A_edges, C, N)
    kernel, root = _charbonnier(r, smoothing)
    cost = (w * kernel).sum((0, 1))
    return Evaluation(cost, (N, r, root, phi_c, phi_az, A_edges, C))


def linearize(model, X, Z, w, a_index, c_index, smoothing, step_dtype) -> Linearization:
    """Cost, gradient, weights and Jacobians at node poses ``X`` ``(7, N, B)``."""
    ev = evaluate(model, X, Z, w, a_index, c_index, smoothing)
    return linearize_at(model, ev, Z, w, smoothing, step_dtype)


def linearize_at(model, ev: Evaluation, Z, w, smoothing, step_dtype) -> Linearization:
    """Gradient, weights and Jacobians at an evaluated estimate.

    Cost and gradient are in the problem's dtype, the gradient computed without forming any
    matrix (``J^T u`` applied as vector operations), so the stationary point is exact; the
    Jacobian blocks, which only shape the step, are built in ``step_dtype``.
    """
    sd = step_dtype
    if model == "se3":
        N, rho, phi, A_edges, C, d, wr = ev.parts
        coef = soa.so3_coefficients(phi)
        p, q = soa.jr_inv_se3_t_apply(rho, phi, wr, coef)
        # S = C^-1 A: Ad(S) moves a perturbation of A onto C.
        qc_inv = soa.conjugate(C[3:, N:])
        S = torch.cat([-soa.qrot(qc_inv, d[:, N:]), soa.qmul(qc_inv, A_edges[3:])])
        qs_inv = soa.conjugate(S[3:])
        pe, qe = p[:, N:], q[:, N:]
        grad_a = -torch.cat([soa.qrot(qs_inv, pe), soa.qrot(qs_inv, qe - soa.cross(S[:3], pe))])
        K, L = soa.jr_inv_se3_blocks(rho.to(sd), phi.to(sd), coef.to(sd))
        S = S.to(sd)
        R_S = soa.rotation_matrix(S[3:])
        Ke, Le = K[:, :, N:], L[:, :, N:]
        KR = soa.mm(Ke, R_S)
        La = -soa.mm(soa.mm(Ke, soa.hat(S[:3])) + Le, R_S)
        jc, ja = Jacobian(K, L, K), Jacobian(-KR, La, -KR)
        return Linearization(ev.cost, torch.cat([p, q]), grad_a, w.to(sd), None, jc, ja)
    N, r, root, phi_c, phi_az, A_edges, C = ev.parts
    u = w * r / root
    ut, ur = u[:3], u[3:]
    coef_c = soa.so3_coefficients(phi_c)
    coef_az = soa.so3_coefficients(phi_az[:, N:])
    grad_c = torch.cat(
        [soa.qrot(soa.conjugate(C[3:]), ut), 0.5 * soa.jr_inv_so3_t_apply(phi_c, ur, coef_c)]
    )
    rat = soa.qrot(soa.conjugate(A_edges[3:]), ut[:, N:])
    back = soa.qrot(Z[3:, N:], soa.jr_inv_so3_t_apply(phi_az[:, N:], ur[:, N:], coef_az))
    grad_a = -torch.cat([rat, soa.cross(Z[:3, N:], rat) + 0.5 * back])
    C32, A32, Z32 = C.to(sd), A_edges.to(sd), Z[:, N:].to(sd)
    jc = Jacobian(
        soa.rotation_matrix(C32[3:]), None, 0.5 * soa.jr_inv_so3(phi_c.to(sd), coef_c.to(sd))
    )
    R_A = soa.rotation_matrix(A32[3:])
    R_Z = soa.rotation_matrix(Z32[3:])
    half_az = 0.5 * soa.jr_inv_so3(phi_az[:, N:].to(sd), coef_az.to(sd))
    ja = Jacobian(-R_A, soa.mm(R_A, soa.hat(Z32[:3])), -soa.mm(half_az, soa.mt(R_Z)))
    root32 = root.to(sd)
    w32 = w.to(sd)
    curv = w32 * (smoothing * smoothing) / (root32 * root32 * root32)
    return Linearization(ev.cost, grad_c, grad_a, curv, w32 / root32, jc, ja)
