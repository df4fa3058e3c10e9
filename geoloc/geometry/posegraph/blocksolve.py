"""Block tridiagonal normal equations of the chains, solved by batched block elimination.

Each window's ``6N x 6N`` matrix has diagonal blocks ``D[:, :, k] = H[k, k]`` and
sub-diagonal blocks ``A[:, :, k] = H[k, k-1]`` (``A[:, :, 0]`` is zero), stored ``(s, s, n,
B)`` (``s = 6``, ``n = N`` for the chains; the solvers take any ``s``). Cyclic reduction
halves the system until at most :data:`SEQUENTIAL_MAX` blocks are left, which are eliminated
from both ends at once (:func:`_solve_twisted`). Work and memory are ``O(N)``; every
operation is differentiable.

Which function to use: :func:`assemble` and :func:`node_sum` to build, :func:`solve_block_tridiagonal`
to solve.
"""

from __future__ import annotations

import torch

from geoloc.geometry.lie import mm, mt

__all__ = ["Blocks", "FullBlocks", "assemble", "node_sum", "solve_block_tridiagonal", "spd_solve"]

# The 3x3 blocks (top-left, top-right, bottom-left, bottom-right) of 6x6 matrices, each
# (3, 3, K, B); bottom-left is None in a symmetric matrix (it is then top-right^T).
FullBlocks = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
Blocks = tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]


def spd_solve(A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve ``A x = rhs`` for SPD ``A`` ``(s, s, *)`` and ``rhs`` ``(s, r, *)`` by Cholesky,
    column by column (products fused into ``addcmul``: these kernels are bound by the per-op
    overhead)."""
    s = A.shape[0]
    cols: list[torch.Tensor] = []  # L[j:, j]
    inv_diag: list[torch.Tensor] = []  # 1 / L[j, j]
    for j in range(s):
        acc = A[j:, j]
        for k in range(j):
            acc = torch.addcmul(acc, cols[k][j - k :], cols[k][j - k], value=-1)
        inv = torch.rsqrt(acc[0])
        inv_diag.append(inv)
        cols.append(acc * inv)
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


# Systems of at most this many blocks are solved by two-sided block elimination, which
# does half the work of a cyclic reduction level in about n / 2 sequential steps.
SEQUENTIAL_MAX = 8


def _pad_odd(
    D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Append an identity block, uncoupled and with zero right-hand side."""
    s, B = D.shape[0], D.shape[-1]
    eye = torch.eye(s, dtype=D.dtype, device=D.device)[:, :, None, None].expand(s, s, 1, B)
    D = torch.cat([D, eye], dim=2)
    A = torch.cat([A, torch.zeros_like(A[:, :, :1])], dim=2)
    return D, A, torch.cat([rhs, torch.zeros_like(rhs[:, :1])], dim=1)


def _solve_twisted(D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Block elimination from both ends at once (a twisted factorization): for ``n = 2m + 1``
    blocks, ``0, ..., m-1`` and ``n-1, ..., m+1`` in the same batched operations (stacked on a
    side axis), then the middle block ``m``, then back-substitution on both sides."""
    n = D.shape[2]
    if n % 2 == 0:
        D, A, rhs = _pad_odd(D, A, rhs)
    s, _, n_odd, B = D.shape
    m = n_odd // 2
    if m == 0:
        return spd_solve(D[:, :, 0], rhs[:, :1])
    # Side 0 walks down: block i couples to i-1 through H[i, i-1] = A[i]. Side 1 walks up:
    # block n-1-i couples to n-i through H[n-1-i, n-i] = A[n-i]^T.
    diag = torch.stack([D[:, :, :m], D[:, :, m + 1 :].flip(2)], dim=3)  # (s, s, m, 2, B)
    couple = torch.stack([A[:, :, 1 : m + 1], mt(A[:, :, m + 1 :].flip(2))], dim=3)
    b = torch.stack([rhs[:, :m], rhs[:, m + 1 :].flip(1)], dim=2)  # (s, m, 2, B)
    S, y = diag[:, :, 0], b[:, 0]
    X: list[torch.Tensor] = []
    z: list[torch.Tensor] = []
    for i in range(m):
        G = couple[:, :, i]
        sol = spd_solve(S, torch.cat([mt(G), y[:, None]], dim=1))
        X.append(sol[:, :s])
        z.append(sol[:, s])
        update = mm(G, sol)
        if i + 1 < m:
            S = diag[:, :, i + 1] - update[:, :s]
            y = b[:, i + 1] - update[:, s]
    update = update.sum(2)  # the middle block gets both sides' Schur updates
    x_mid = spd_solve(D[:, :, m] - update[:, :s], (rhs[:, m] - update[:, s])[:, None])[:, 0]
    x = x_mid[:, None].expand(s, 2, B)
    sides: list[torch.Tensor] = [x] * m
    for i in range(m - 1, -1, -1):
        x = z[i] - (X[i] * x[None]).sum(1)
        sides[i] = x
    out = torch.stack(sides, dim=1)  # (s, m, 2, B): blocks i and n-1-i
    return torch.cat([out[:, :, 0], x_mid[:, None], out[:, :, 1].flip(1)], dim=1)[:, :n]


def solve_block_tridiagonal(D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``x`` ``(s, n, B)`` solving ``H x = rhs`` for SPD block tridiagonal ``H`` (``D``, ``A``
    ``(s, s, n, B)``, ``A[:, :, 0]`` unread)."""
    s, _, n, B = D.shape
    if n <= SEQUENTIAL_MAX:
        return _solve_twisted(D, A, rhs)
    if n % 2:
        D, A, rhs = _pad_odd(D, A, rhs)
    # Odd block 2k+1 couples to 2k through Ao[k] = H[2k+1, 2k] and to 2k+2 through
    # An[k] = H[2k+2, 2k+1] (zero past the end).
    Ao = A[:, :, 1::2]
    An = torch.cat([A[:, :, 2::2], torch.zeros_like(A[:, :, :1])], dim=2)
    sol = spd_solve(D[:, :, 1::2], torch.cat([Ao, mt(An), rhs[:, None, 1::2]], dim=1))
    left = mm(mt(Ao), sol)  # what each even node gets from the odd node after it
    right = mm(An, sol)  # ... and from the odd node before it, one block down:
    right = torch.cat([torch.zeros_like(right[:, :, :1]), right[:, :, :-1]], dim=2)
    D_even = D[:, :, 0::2] - left[:, :s] - right[:, s : 2 * s]
    A_even = -right[:, :s]
    b_even = rhs[:, 0::2] - left[:, 2 * s] - right[:, 2 * s]
    x_even = solve_block_tridiagonal(D_even, A_even, b_even)
    x_next = torch.cat([x_even[:, 1:], torch.zeros_like(x_even[:, :1])], dim=1)
    x_odd = (
        sol[:, 2 * s]
        - (sol[:, :s] * x_even[None]).sum(1)
        - (sol[:, s : 2 * s] * x_next[None]).sum(1)
    )
    return torch.stack([x_even, x_odd], dim=2).reshape(s, -1, B)[:, :n]


def node_sum(prior_part: torch.Tensor, c_part: torch.Tensor, a_part: torch.Tensor) -> torch.Tensor:
    """Sum per-factor node quantities ``(..., N or N-1, B)`` onto the nodes ``(..., N, B)``."""
    out = prior_part.clone()
    out[..., 1:, :] += c_part
    out[..., :-1, :] += a_part
    return out


def assemble(H_cc: Blocks, H_aa: Blocks, H_ac: FullBlocks) -> tuple[torch.Tensor, torch.Tensor]:
    """``D, A`` ``(6, 6, N, B)`` from the 3x3 blocks ``(TL, TR, BL, BR)`` ``(3, 3, K, B)`` of
    the factors' ``H_cc`` (every factor), ``H_aa`` and ``H_ac`` (every edge)."""
    N = H_cc[0].shape[2] - H_aa[0].shape[2]
    # Sum the blocks on the nodes before building 6x6 matrices: fewer bytes to move.
    tl, tr, br = (
        node_sum(c[:, :, :N], c[:, :, N:], a)
        for c, a in zip((H_cc[0], H_cc[1], H_cc[3]), (H_aa[0], H_aa[1], H_aa[3]), strict=True)
    )
    # Written block by block into one buffer: no intermediate concatenations.
    D = tl.new_empty(6, 6, *tl.shape[2:])
    D[:3, :3], D[:3, 3:], D[3:, :3], D[3:, 3:] = tl, tr, mt(tr), br
    # A[i] = H[i, i-1] = H_ca of edge i-1 = H_ac^T; A[0] is zero.
    tl, tr, bl, br = (mt(m) for m in H_ac)
    A = tl.new_empty(6, 6, N, *tl.shape[3:])
    A[:, :, 0] = 0
    A[:3, :3, 1:], A[:3, 3:, 1:], A[3:, :3, 1:], A[3:, 3:, 1:] = tl, bl, tr, br
    return D, A
