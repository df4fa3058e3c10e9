"""Batched Levenberg-Marquardt on SE(3)^N with the retraction ``X <- X Exp(delta)``.

All ``B`` windows advance in the same tensor operations; each keeps its own damping
``lambda``, accepts a step only when its cost decreases, and stops on its own. Damping is
Marquardt's: ``(H + lambda diag(H)) delta = -g``, with ``lambda`` divided by 10 after an
accepted step and multiplied by 10 after a rejected one.

A window has converged when an accepted step lowers the cost by at most ``tol`` times the
cost, when a step changes the cost by no more than floating-point resolution (the estimate
cannot improve at this precision), or when its cost is zero. It fails when ``lambda``
exceeds :data:`LAMBDA_MAX` or the iterations run out; :class:`LMState` records which.

Differentiation is by unrolling: every iteration is made of differentiable torch
operations (selection between the old and new estimate is ``torch.where``), so autograd
differentiates the returned iterate itself. As the iterations converge, that derivative
converges to the implicit-function derivative of the optimum.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from geoloc.geometry.lie import retract
from geoloc.geometry.posegraph.blocksolve import BlockLayout, solve_block_tridiagonal
from geoloc.geometry.posegraph.residuals import Linearization

__all__ = ["LAMBDA_MAX", "LMState", "levenberg_marquardt"]

LAMBDA_INIT = 1e-4
LAMBDA_MIN = 1e-12
LAMBDA_MAX = 1e10

# Status codes per window.
RUNNING, CONVERGED, DAMPING_LIMIT, ITERATION_LIMIT = 0, 1, 2, 3
STATUS_NAMES = {
    CONVERGED: "converged",
    DAMPING_LIMIT: f"damping exceeded {LAMBDA_MAX:g} without a decrease",
    ITERATION_LIMIT: "max_iterations reached",
}


@dataclass
class LMState:
    """Outcome of :func:`levenberg_marquardt` for ``B`` windows."""

    poses: torch.Tensor  # (B, N, 7)
    cost: torch.Tensor  # (B,)
    iterations: torch.Tensor  # (B,) int64, iterations each window used
    status: torch.Tensor  # (B,) int64 status code
    cost_history: torch.Tensor  # (T + 1, B) cost after each iteration (T = iterations run)


def _normal_equations(lin: Linearization, layout: BlockLayout, num_priors: int):
    N = num_priors
    jc, ja = lin.jac_c, lin.jac_a
    wjc = lin.weights[..., None] * jc
    wja = lin.weights[:, N:, :, None] * ja
    h_ac = ja.mT @ wjc[:, N:]
    blocks = torch.cat([jc.mT @ wjc, ja.mT @ wja, h_ac, h_ac.mT], dim=1)
    wr = lin.weighted_residual[..., None]
    g_c = (jc.mT @ wr).squeeze(-1)
    g_a = (ja.mT @ wr[:, N:]).squeeze(-1)
    return layout.assemble(blocks, g_c, g_a)


def levenberg_marquardt(
    linearize: Callable[[torch.Tensor], Linearization],
    X0: torch.Tensor,
    layout: BlockLayout,
    max_iterations: int,
    tol: float,
) -> LMState:
    """Minimize the cost that ``linearize`` evaluates, from ``X0`` ``(B, N, 7)``."""
    B, N, _ = X0.shape
    dtype, device = X0.dtype, X0.device
    resolution = 64 * torch.finfo(dtype).eps
    X = X0
    lin = linearize(X)
    cost = lin.cost
    D, A, g = _normal_equations(lin, layout, N)
    lam = torch.full((B,), LAMBDA_INIT, dtype=dtype, device=device)
    status = torch.where(
        cost == 0,
        torch.full((B,), CONVERGED, device=device),
        torch.full((B,), RUNNING, device=device),
    )
    iterations = torch.zeros(B, dtype=torch.int64, device=device)
    history = [cost.detach()]
    for _ in range(max_iterations):
        active = status == RUNNING
        if not bool(active.any()):
            break
        diag = torch.diagonal(D, dim1=-2, dim2=-1)
        damped = D + torch.diag_embed(lam[:, None, None] * diag)
        delta = solve_block_tridiagonal(damped, A, -g).reshape(B, -1, 6)[:, :N]
        X_new = retract(X, delta)
        lin_new = linearize(X_new)
        cost_new = lin_new.cost
        change = cost - cost_new
        accept = active & (cost_new < cost)
        flat = change.abs() <= resolution * cost
        done = active & (flat | (accept & (change <= tol * cost)) | (accept & (cost_new == 0)))
        keep = accept.view(B, 1, 1)
        X = torch.where(keep, X_new, X)
        D_new, A_new, g_new = _normal_equations(lin_new, layout, N)
        keep4 = accept.view(B, 1, 1, 1)
        D = torch.where(keep4, D_new, D)
        A = torch.where(keep4, A_new, A)
        g = torch.where(keep, g_new, g)
        cost = torch.where(accept, cost_new, cost)
        lam = torch.where(accept, (lam * 0.1).clamp_min(LAMBDA_MIN), lam * 10)
        iterations = iterations + active.to(torch.int64)
        status = torch.where(done, torch.full_like(status, CONVERGED), status)
        stuck = (status == RUNNING) & (lam > LAMBDA_MAX)
        status = torch.where(stuck, torch.full_like(status, DAMPING_LIMIT), status)
        history.append(cost.detach())
    status = torch.where(status == RUNNING, torch.full_like(status, ITERATION_LIMIT), status)
    return LMState(X, cost, iterations, status, torch.stack(history))
