"""Batched Levenberg-Marquardt on SE(3)^N with the retraction ``X <- X Exp(delta)``.

All ``B`` windows advance in the same tensor operations, each with its own damping and stop
(the rules: docs/posegraph.md, "Solver"): Marquardt's ``(H + lambda diag(M)) delta = -g``,
``M = J^T diag(damp) J``, with Nielsen's update of ``lambda``; a step is accepted when the cost
does not rise beyond its resolution (:func:`cost_resolution`). A window has converged when its
last step is at most ``step_tol`` and it lowered the cost by at most ``tol`` times the cost, or
changed it by no more than its resolution, or the cost is zero; it fails when ``lambda``
exceeds :data:`LAMBDA_MAX` or the iterations run out. Every iteration is
differentiable torch code (the choice of estimate is ``torch.where``): autograd
differentiates the returned iterate, which converges to the implicit-function derivative.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal, NamedTuple, overload

import torch

from geoloc.geometry.lie import mm, mt, retract
from geoloc.geometry.posegraph.blocksolve import (
    Blocks,
    FullBlocks,
    assemble,
    node_sum,
    solve_block_tridiagonal,
)
from geoloc.geometry.posegraph.residuals import Evaluation, Jacobian, Linearization

__all__ = ["LAMBDA_MAX", "LMState", "cost_resolution", "levenberg_marquardt", "normal_equations"]

LAMBDA_INIT = 1e-4
LAMBDA_MIN = 1e-12
LAMBDA_MAX = 1e10

RUNNING, CONVERGED, DAMPING_LIMIT, ITERATION_LIMIT = 0, 1, 2, 3
STATUS_NAMES = {
    CONVERGED: "converged",
    DAMPING_LIMIT: f"damping exceeded {LAMBDA_MAX:g} without a decrease",
    ITERATION_LIMIT: "max_iterations reached",
}


class LMState(NamedTuple):
    """Outcome of :func:`levenberg_marquardt` (and of the fused kernel) for ``B`` windows."""

    poses: torch.Tensor  # (7, N, B)
    cost: torch.Tensor  # (B,)
    iterations: torch.Tensor  # (B,) int64
    status: torch.Tensor  # (B,) int64 status code
    cost_history: torch.Tensor  # (T + 1, B)


def cost_resolution(dtype: torch.dtype, terms: int) -> float:
    """Relative resolution of a cost summed from ``terms`` terms: about ``sqrt(terms)`` roundings."""
    return 64 * torch.finfo(dtype).eps * max(1.0, math.sqrt(terms))


def _slice(J: Jacobian, start: int) -> Jacobian:
    L = None if J.L is None else J.L[:, :, start:]
    return Jacobian(J.K1[:, :, start:], L, J.K2[:, :, start:])


@overload
def _jtwj(Ja: Jacobian, Jb: Jacobian, w: torch.Tensor, symmetric: Literal[True]) -> Blocks: ...
@overload
def _jtwj(Ja: Jacobian, Jb: Jacobian, w: torch.Tensor, symmetric: Literal[False]) -> FullBlocks: ...
def _jtwj(Ja: Jacobian, Jb: Jacobian, w: torch.Tensor, symmetric: bool) -> Blocks:
    """The 3x3 blocks ``(TL, TR, BL, BR)`` of ``Ja^T diag(w) Jb``, each ``(3, 3, F, B)``.

    ``BL`` is ``None`` when ``symmetric`` (``Ja is Jb``; it is then ``TR^T``). ``Ja.L`` is set
    wherever ``Jb.L`` is or ``symmetric`` is false (it is the edges' ``dr/dA``).
    """
    w1, w2 = w[:3, None], w[3:, None]
    wk1 = w1 * Jb.K1
    k1t = mt(Ja.K1)
    top_left = mm(k1t, wk1)
    bottom_right = mm(mt(Ja.K2), w2 * Jb.K2)
    if Jb.L is not None and Ja.L is not None:
        wl = w1 * Jb.L
        top_right = mm(k1t, wl)
        bottom_right = bottom_right + mm(mt(Ja.L), wl)
    else:
        top_right = torch.zeros_like(top_left)
    bottom_left = None if symmetric or Ja.L is None else mm(mt(Ja.L), wk1)
    return top_left, top_right, bottom_left, bottom_right


def _diag_jtwj(J: Jacobian, w: torch.Tensor) -> torch.Tensor:
    """``diag(J^T diag(w) J)`` as ``(6, F, B)``."""
    w1, w2 = w[:3, None], w[3:, None]
    top = (w1 * J.K1 * J.K1).sum(0)
    bottom = (w2 * J.K2 * J.K2).sum(0)
    if J.L is not None:
        bottom = bottom + (w1 * J.L * J.L).sum(0)
    return torch.cat([top, bottom])


def normal_equations(
    lin: Linearization,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``D, A`` ``(6, 6, N, B)``, gradient and damping diagonal ``(6, N, B)``."""
    N = lin.grad_c.shape[1] - lin.grad_a.shape[1]
    jc, ja = lin.jac_c, lin.jac_a
    ce = lin.curv[:, N:]
    D, A = assemble(
        _jtwj(jc, jc, lin.curv, True), _jtwj(ja, ja, ce, True), _jtwj(ja, _slice(jc, N), ce, False)
    )
    g = node_sum(lin.grad_c[:, :N], lin.grad_c[:, N:], lin.grad_a)
    if lin.damp is None:
        damp = torch.diagonal(D, dim1=0, dim2=1).permute(2, 0, 1)
    else:
        dc = _diag_jtwj(jc, lin.damp)
        damp = node_sum(dc[:, :N], dc[:, N:], _diag_jtwj(ja, lin.damp[:, N:]))
    return D, A, g, damp


def _choose(
    accept: torch.Tensor, everyone: bool, new: Sequence[torch.Tensor], old: Sequence[torch.Tensor]
) -> list[torch.Tensor]:
    """Per window, ``new`` where its step was accepted, else ``old`` (``everyone``: all were)."""
    if everyone:
        return list(new)
    return [torch.where(accept, n, o) for n, o in zip(new, old, strict=True)]


def levenberg_marquardt(
    evaluate: Callable[[torch.Tensor], Evaluation],
    linearize: Callable[[Evaluation], Linearization],
    X0: torch.Tensor,
    max_iterations: int,
    tol: float,
    step_tol: float = float("inf"),
) -> LMState:
    """Minimize the cost ``evaluate`` computes, from ``X0`` ``(7, N, B)``; ``linearize`` (only
    called where some window will step) gives gradient and Jacobians. The normal equations
    are solved in the Jacobians' dtype; cost, gradient and estimate stay in ``X0``'s."""
    B = X0.shape[-1]
    dtype, device = X0.dtype, X0.device
    X = X0
    ev = evaluate(X)
    lin = linearize(ev)
    terms = lin.grad_c.shape[0] * (lin.grad_c.shape[1] + lin.grad_a.shape[1])
    resolution = cost_resolution(dtype, terms)
    cost = ev.cost
    D, A, g, damp = normal_equations(lin)
    lam = torch.full((B,), LAMBDA_INIT, dtype=dtype, device=device)
    nu = torch.full((B,), 2.0, dtype=dtype, device=device)
    status = torch.where(cost == 0, CONVERGED, RUNNING).to(torch.int64)
    iterations = torch.zeros(B, dtype=torch.int64, device=device)
    history = [cost.detach()]
    for _ in range(max_iterations):
        active = status == RUNNING
        if not bool(active.any()):
            break
        lam_s = lam.to(D.dtype)
        damped = D.clone()  # plus lambda diag(M), added on the diagonal only
        damped.diagonal(dim1=0, dim2=1).add_(
            (lam_s * damp.clamp_min(torch.finfo(D.dtype).tiny)).permute(1, 2, 0)
        )
        step = solve_block_tridiagonal(damped, A, -g.to(D.dtype))
        # Model decrease -g.d - d.H d / 2 with (H + lam M) d = -g: (-g.d + lam d.M d) / 2.
        gd = (g * step.to(dtype)).sum((0, 1))
        dmd = (damp * step * step).sum((0, 1)).to(dtype)
        predicted = 0.5 * (lam * dmd - gd)
        delta = step.to(dtype)
        X_new = retract(X, delta, 0)
        ev_new = evaluate(X_new)
        cost_new = ev_new.cost
        change = cost - cost_new
        noise = resolution * cost
        # Accept within rounding of the cost, so that the last tiny steps can still move X.
        accept = active & ((cost_new < cost) | ((cost_new <= cost + noise) & (lam <= 1)))
        small_step = delta.abs().amax((0, 1)) <= step_tol
        flat = change.abs() <= noise
        done = active & small_step & (flat | (accept & ((change <= tol * cost) | (cost_new == 0))))
        iterations = iterations + active.to(torch.int64)
        status = torch.where(done, CONVERGED, status)
        everyone = bool(accept.all())
        X, cost = _choose(accept, everyone, (X_new, cost_new), (X, cost))
        history.append(cost.detach())
        if not bool((status == RUNNING).any()):
            break  # nobody needs the new normal equations
        if bool(accept.any()):  # else every window keeps its current linearization
            new = normal_equations(linearize(ev_new))
            D, A, g, damp = _choose(accept, everyone, new, (D, A, g, damp))
        # Nielsen's rule: shrink lambda by how well the quadratic model predicted the decrease.
        gain = change / predicted.clamp_min(torch.finfo(dtype).tiny)
        shrink = torch.clamp(1 - (2 * gain - 1) ** 3, min=1 / 3)
        # Windows that have stopped keep their lambda: grown on and on, it would overflow and
        # turn their (discarded) steps into NaN, which leaks into the unrolled derivatives.
        rejected = active & ~accept
        lam = torch.where(accept, (lam * shrink).clamp_min(LAMBDA_MIN), lam)
        lam = torch.where(rejected, lam * nu, lam)
        nu = torch.where(accept, torch.full_like(nu, 2.0), torch.where(rejected, nu * 2, nu))
        status = torch.where((status == RUNNING) & (lam > LAMBDA_MAX), DAMPING_LIMIT, status)
    status = torch.where(status == RUNNING, ITERATION_LIMIT, status)
    return LMState(X, cost, iterations, status, torch.stack(history))
