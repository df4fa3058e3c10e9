"""Block-banded normal equations of a pose graph, solved by batched block cyclic reduction.

Layout: the ``N`` nodes are grouped into ``n = ceil(N / b)`` super-nodes of ``b`` consecutive
nodes, where ``b`` is the graph's bandwidth (the largest ``|i - j|`` over its edges, 1 for a
chain). Every edge then joins nodes in the same or in neighbouring super-nodes, so the
``6N x 6N`` Gauss-Newton matrix is block *tridiagonal* with ``s x s`` blocks, ``s = 6 b``:
diagonal blocks ``D[k] = H[k, k]`` and sub-diagonal blocks ``A[k] = H[k, k-1]`` (``A[0]``
is zero). Padding nodes (up to ``n b``) get identity diagonal blocks and zero right-hand sides.
A graph whose bandwidth is at least half its length is stored as one dense block (``n = 1``).

Cyclic reduction eliminates the odd super-nodes in one batched step, which leaves a block
tridiagonal system of half the size on the even ones (its Schur complement), recurses, and
back-substitutes: ``O(log n)`` sequential levels of batched ``s x s`` solves and products,
``O(N b^2)`` work and memory in total. Every operation is an ordinary differentiable torch op.

Which function to use: :class:`BlockLayout` to assemble, :func:`solve_block_tridiagonal` to solve.
"""

from __future__ import annotations

import torch

__all__ = ["BlockLayout", "solve_block_tridiagonal"]


def _shift_down(x: torch.Tensor) -> torch.Tensor:
    """``y[:, k] = x[:, k-1]``, ``y[:, 0] = 0`` along dimension 1."""
    return torch.cat([torch.zeros_like(x[:, :1]), x[:, :-1]], dim=1)


def solve_block_tridiagonal(D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve ``H x = rhs`` for a symmetric positive definite block tridiagonal ``H``.

    Args:
        D: ``(B, n, s, s)`` diagonal blocks ``H[k, k]``.
        A: ``(B, n, s, s)`` sub-diagonal blocks ``H[k, k-1]`` (``A[:, 0]`` is not read).
        rhs: ``(B, n, s)``.

    Returns:
        ``x`` ``(B, n, s)``.
    """
    B, n, s, _ = D.shape
    if n == 1:
        return torch.linalg.solve(D[:, 0], rhs[:, 0]).unsqueeze(1)
    if n % 2:
        eye = torch.eye(s, dtype=D.dtype, device=D.device).expand(B, 1, s, s)
        D = torch.cat([D, eye], dim=1)
        A = torch.cat([A, torch.zeros_like(A[:, :1])], dim=1)
        rhs = torch.cat([rhs, torch.zeros_like(rhs[:, :1])], dim=1)
    # Odd node 2k+1 couples to even 2k through Ao[k] = H[2k+1, 2k] and to even 2k+2
    # through An[k] = H[2k+2, 2k+1] (zero past the end).
    Ao = A[:, 1::2]
    An = torch.cat([A[:, 2::2], torch.zeros_like(A[:, :1])], dim=1)
    sol = torch.linalg.solve(
        D[:, 1::2], torch.cat([Ao, An.mT, rhs[:, 1::2, :, None]], dim=-1)
    )  # [Do^-1 Ao, Do^-1 An^T, Do^-1 b_odd]
    X1, X2, y = sol[..., :s], sol[..., s : 2 * s], sol[..., 2 * s]
    left = Ao.mT @ sol  # contributions of the odd node to the right of each even one
    right = _shift_down(An @ sol)  # ... and of the odd node to its left
    D_even = D[:, 0::2] - left[..., :s] - right[..., s : 2 * s]
    A_even = -right[..., :s]
    b_even = rhs[:, 0::2] - left[..., 2 * s] - right[..., 2 * s]
    x_even = solve_block_tridiagonal(D_even, A_even, b_even)
    x_next = torch.cat([x_even[:, 1:], torch.zeros_like(x_even[:, :1])], dim=1)
    x_odd = y - (X1 @ x_even[..., None]).squeeze(-1) - (X2 @ x_next[..., None]).squeeze(-1)
    x = torch.stack([x_even, x_odd], dim=2).reshape(B, -1, s)
    return x[:, :n]


class BlockLayout:
    """Where each 6x6 block of the normal equations goes in the tridiagonal storage.

    Factors are the ``N`` priors (prior ``k`` acts on node ``k``) followed by the ``E`` edges
    ``(a_index[e], c_index[e])``. :meth:`assemble` takes their blocks stacked as
    ``[H_cc of every factor, H_aa, H_ac, H_ca of every edge]``.
    """

    def __init__(self, num_nodes: int, a_index: torch.Tensor, c_index: torch.Tensor) -> None:
        N = num_nodes
        device = a_index.device
        span = int((a_index - c_index).abs().max()) if a_index.numel() else 1
        b = N if 2 * span >= N else span
        n = -(-N // b)
        self.num_nodes, self.group, self.num_groups = N, b, n
        self.size = 6 * b
        self.c_all = torch.cat([torch.arange(N, device=device), c_index])
        self.a_edges = a_index
        rows = torch.cat([self.c_all, a_index, a_index, c_index])
        cols = torch.cat([self.c_all, a_index, c_index, a_index])
        R, C = rows // b, cols // b
        flat = (R * b + rows % b) * b + cols % b
        diag, sub = R == C, R == C + 1
        self.diag_select = torch.nonzero(diag).squeeze(1)
        self.diag_target = flat[diag]
        self.sub_select = torch.nonzero(sub).squeeze(1)
        self.sub_target = flat[sub]
        pad = torch.zeros(n * b * 6, device=device)
        pad[N * 6 :] = 1
        self.padding_diagonal = pad.view(n, self.size) if n * b > N else None

    def assemble(
        self, blocks: torch.Tensor, grad_c: torch.Tensor, grad_a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Scatter factor blocks into ``D, A`` ``(B, n, s, s)`` and the gradient ``g`` ``(B, n, s)``.

        Args:
            blocks: ``(B, F + 3E, 6, 6)`` stacked as the class docstring says.
            grad_c: ``(B, F, 6)`` gradient contribution of every factor to its ``c`` node.
            grad_a: ``(B, E, 6)`` gradient contribution of every edge to its ``a`` node.
        """
        B = blocks.shape[0]
        b, n, s = self.group, self.num_groups, self.size
        out = blocks.new_zeros(B, n * b * b, 6, 6)
        out.index_add_(1, self.diag_target, blocks[:, self.diag_select])
        D = out.view(B, n, b, b, 6, 6).permute(0, 1, 2, 4, 3, 5).reshape(B, n, s, s)
        if n > 1:
            out = blocks.new_zeros(B, n * b * b, 6, 6)
            out.index_add_(1, self.sub_target, blocks[:, self.sub_select])
            A = out.view(B, n, b, b, 6, 6).permute(0, 1, 2, 4, 3, 5).reshape(B, n, s, s)
        else:
            A = torch.zeros_like(D)
        g = grad_c.new_zeros(B, n * b, 6)
        g.index_add_(1, self.c_all, grad_c)
        g.index_add_(1, self.a_edges, grad_a)
        if self.padding_diagonal is not None:
            D = D + torch.diag_embed(self.padding_diagonal.to(D.dtype))
        return D, A, g.reshape(B, n, s)
