"""Block-banded normal equations of a pose graph, solved by batched block elimination.

Layout (component-first, see :mod:`.residuals`): the ``N`` nodes are grouped into
``n = ceil(N / b)`` super-nodes of ``b`` consecutive nodes, ``b`` the graph's bandwidth (the
largest ``|i - j|`` over its edges: 1 for a chain). Every edge then joins nodes of the same or
of neighbouring super-nodes, so the ``6N x 6N`` Gauss-Newton matrix of each window is block
*tridiagonal* with ``s x s`` blocks, ``s = 6 b``: diagonal blocks ``D[:, :, k] = H[k, k]`` and
sub-diagonal blocks ``A[:, :, k] = H[k, k-1]`` (``A[:, :, 0]`` is zero), stored
``(s, s, n, B)``. Padding nodes get identity blocks and zero right-hand sides. A graph whose
bandwidth is at least half its length is one dense block (``n = 1``).

Cyclic reduction eliminates the odd super-nodes in one batched step, leaving a block
tridiagonal system of half the size on the even ones (their Schur complement), recurses, and
back-substitutes, until at most :data:`SEQUENTIAL_MAX` super-nodes are left; those (and any
short system, such as a 7-node window) are eliminated from both ends at once, meeting in the
middle (:func:`_solve_twisted`): about ``log2(n / 8) + 4`` sequential steps in all, each a
batch of ``s x s`` Cholesky solves and products, ``O(N b^2)`` work and memory. All operations
are differentiable torch ops.

Which function to use: :class:`BlockLayout` to assemble, :func:`solve_block_tridiagonal` to solve.
"""

from __future__ import annotations

import torch

from geoloc.geometry.lie import mm, mt

__all__ = ["BlockLayout", "Blocks", "FullBlocks", "solve_block_tridiagonal", "spd_solve"]

# The 3x3 blocks (top-left, top-right, bottom-left, bottom-right) of 6x6 matrices, each
# (3, 3, K, B); bottom-left is None in a symmetric matrix (it is then top-right^T).
FullBlocks = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
Blocks = tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]


def _shift_down(x: torch.Tensor, dim: int) -> torch.Tensor:
    """``y[k] = x[k-1]``, ``y[0] = 0`` along ``dim``."""
    zero = torch.zeros_like(x.narrow(dim, 0, 1))
    return torch.cat([zero, x.narrow(dim, 0, x.shape[dim] - 1)], dim=dim)


# Above this size, spd_solve hands the systems to LAPACK (batch-first) instead.
_UNROLL_MAX = 12


def _cholesky_columns(A: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Cholesky factor of ``(s, s, *)`` SPD matrices: its columns ``L[j:, j]`` and ``1 / L[j, j]``.

    Products are fused into ``addcmul`` (one op instead of two: these kernels are bound by
    the per-op overhead, not by arithmetic).
    """
    s = A.shape[0]
    cols: list[torch.Tensor] = []
    inv_diag: list[torch.Tensor] = []
    for j in range(s):
        acc = A[j:, j]
        for k in range(j):
            acc = torch.addcmul(acc, cols[k][j - k :], cols[k][j - k], value=-1)
        inv = torch.rsqrt(acc[0])
        inv_diag.append(inv)
        cols.append(acc * inv)
    return cols, inv_diag


def spd_solve(A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve ``A x = rhs`` for SPD ``A`` ``(s, s, *)`` and ``rhs`` ``(s, r, *)``."""
    s = A.shape[0]
    if s > _UNROLL_MAX:
        batch = A.shape[2:]
        Ab = A.reshape(s, s, -1).permute(2, 0, 1)
        bb = rhs.reshape(s, rhs.shape[1], -1).permute(2, 0, 1)
        x = torch.cholesky_solve(bb, torch.linalg.cholesky(Ab))
        return x.permute(1, 2, 0).reshape(s, rhs.shape[1], *batch)
    cols, inv_diag = _cholesky_columns(A)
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


# Systems of at most this many super-nodes are solved by two-sided block elimination, which
# does half the work of a cyclic reduction level in about n / 2 sequential steps.
SEQUENTIAL_MAX = 8


def _pad_odd(
    D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Append an identity super-node, uncoupled and with zero right-hand side."""
    s, B = D.shape[0], D.shape[-1]
    eye = torch.eye(s, dtype=D.dtype, device=D.device)[:, :, None, None].expand(s, s, 1, B)
    D = torch.cat([D, eye], dim=2)
    A = torch.cat([A, torch.zeros_like(A[:, :, :1])], dim=2)
    return D, A, torch.cat([rhs, torch.zeros_like(rhs[:, :1])], dim=1)


def _solve_twisted(D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Block elimination from both ends at once (a twisted factorization).

    For ``n = 2m + 1`` super-nodes, one side eliminates ``0, ..., m-1`` and the other
    ``n-1, ..., m+1`` in the same batched operations (stacked on a side axis), then the middle
    super-node ``m`` is solved and both sides back-substitute: ``m`` sequential steps instead
    of the ``n - 1`` of one-sided block Thomas elimination, at the same work.
    """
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
    """Solve ``H x = rhs`` for SPD block tridiagonal ``H``.

    Args:
        D: ``(s, s, n, B)`` diagonal blocks ``H[k, k]``.
        A: ``(s, s, n, B)`` sub-diagonal blocks ``H[k, k-1]`` (``A[:, :, 0]`` is not read).
        rhs: ``(s, n, B)``.

    Returns:
        ``x`` ``(s, n, B)``.
    """
    s, _, n, B = D.shape
    if n <= SEQUENTIAL_MAX:
        return _solve_twisted(D, A, rhs)
    if n % 2:
        D, A, rhs = _pad_odd(D, A, rhs)
    # Odd super-node 2k+1 couples to 2k through Ao[k] = H[2k+1, 2k] and to 2k+2 through
    # An[k] = H[2k+2, 2k+1] (zero past the end).
    Ao = A[:, :, 1::2]
    An = torch.cat([A[:, :, 2::2], torch.zeros_like(A[:, :, :1])], dim=2)
    sol = spd_solve(D[:, :, 1::2], torch.cat([Ao, mt(An), rhs[:, None, 1::2]], dim=1))
    left = mm(mt(Ao), sol)  # what each even node gets from the odd node after it
    right = _shift_down(mm(An, sol), 2)  # ... and from the odd node before it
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


class BlockLayout:
    """Where every 6x6 block of the normal equations goes in the block tridiagonal storage.

    Factors are the ``N`` priors (prior ``k`` on node ``k``) then the ``E`` edges
    ``(a_index[e], c_index[e])``; :meth:`assemble` takes the per-factor blocks ``H_cc``
    ``(6, 6, F, B)``, and per edge ``H_aa`` and ``H_ac`` ``(6, 6, E, B)``.
    """

    def __init__(self, num_nodes: int, a_index: torch.Tensor, c_index: torch.Tensor) -> None:
        N = num_nodes
        device = a_index.device
        E = a_index.numel()
        self.chain = (
            E == N - 1
            and bool((a_index == torch.arange(N - 1, device=device)).all())
            and bool((c_index == a_index + 1).all())
        )
        span = int((a_index - c_index).abs().max()) if E else 1
        b = 1 if self.chain else (N if 2 * span >= N else span)
        n = -(-N // b)
        self.num_nodes, self.group, self.num_groups, self.size = N, b, n, 6 * b
        self.c_all = torch.cat([torch.arange(N, device=device), c_index])
        self.a_edges = a_index
        # Blocks stacked as [H_cc (F), H_aa (E), H_ac (E), H_ca (E)]: their rows and columns.
        rows = torch.cat([self.c_all, a_index, a_index, c_index])
        cols = torch.cat([self.c_all, a_index, c_index, a_index])
        R, C = rows // b, cols // b
        flat = (R * b + rows % b) * b + cols % b
        diag, sub = R == C, R == C + 1
        self.diag_select = torch.nonzero(diag).squeeze(1)
        self.diag_target = flat[diag]
        self.sub_select = torch.nonzero(sub).squeeze(1)
        self.sub_target = flat[sub]
        self.padding = n * b - N
        self.pad_diagonal = None
        if self.padding:
            node = (
                torch.arange(n, device=device)[None, :] * b
                + torch.arange(b, device=device)[:, None]
            )
            pad = (node >= N).to(torch.float64)[:, None, :].expand(b, 6, n).reshape(self.size, n)
            self.pad_diagonal = torch.diag_embed(pad.T).permute(1, 2, 0)[..., None]

    def _group_matrix(self, out: torch.Tensor) -> torch.Tensor:
        b, n, s = self.group, self.num_groups, self.size
        B = out.shape[-1]
        return out.view(6, 6, n, b, b, B).permute(3, 0, 4, 1, 2, 5).reshape(s, s, n, B)

    def group_vector(self, v: torch.Tensor) -> torch.Tensor:
        """Node vectors ``(6, N, B)`` to super-node vectors ``(s, n, B)``."""
        b, n, s = self.group, self.num_groups, self.size
        if self.padding:
            v = torch.cat([v, v.new_zeros(6, self.padding, v.shape[-1])], dim=1)
        return v.view(6, n, b, -1).permute(2, 0, 1, 3).reshape(s, n, -1)

    def ungroup(self, x: torch.Tensor) -> torch.Tensor:
        """Super-node vectors ``(s, n, B)`` back to node vectors ``(6, N, B)``."""
        b, n = self.group, self.num_groups
        return x.view(b, 6, n, -1).permute(1, 2, 0, 3).reshape(6, n * b, -1)[:, : self.num_nodes]

    def node_sum(
        self, prior_part: torch.Tensor, c_part: torch.Tensor, a_part: torch.Tensor
    ) -> torch.Tensor:
        """Sum per-factor node quantities ``(..., F or E, B)`` onto the nodes ``(..., N, B)``."""
        if self.chain:
            out = prior_part.clone()
            out[..., 1:, :] += c_part
            out[..., :-1, :] += a_part
            return out
        out = torch.zeros_like(prior_part)
        out = out.index_add(-2, self.c_all, torch.cat([prior_part, c_part], dim=-2))
        return out.index_add(-2, self.a_edges, a_part)

    def assemble(
        self, H_cc: Blocks, H_aa: Blocks, H_ac: FullBlocks
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``D, A`` ``(s, s, n, B)`` from the factor blocks.

        Each argument holds the 3x3 blocks ``(TL, TR, BL, BR)`` ``(3, 3, K, B)`` of the
        factors' ``H_cc`` (every factor), ``H_aa`` and ``H_ac`` (every edge); ``BL`` is
        ``None`` in the symmetric ``H_cc`` and ``H_aa``.
        """
        N = self.num_nodes
        if self.chain:
            # Sum the blocks on the nodes before building 6x6 matrices: fewer bytes to move.
            tl, tr, br = (
                self.node_sum(c[:, :, :N], c[:, :, N:], a)
                for c, a in zip(
                    (H_cc[0], H_cc[1], H_cc[3]), (H_aa[0], H_aa[1], H_aa[3]), strict=True
                )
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
        full = [_six(*blocks) for blocks in (H_cc, H_aa, H_ac)]
        blocks = torch.cat([*full, mt(full[2])], dim=2)
        B = blocks.shape[-1]
        blocks = blocks.reshape(36, -1, B)
        size = self.num_groups * self.group * self.group
        out = blocks.new_zeros(36, size, B).index_add(
            1, self.diag_target, blocks[:, self.diag_select]
        )
        D = self._group_matrix(out)
        if self.pad_diagonal is not None:
            D = D + self.pad_diagonal.to(D.dtype)
        if self.num_groups == 1:
            return D, torch.zeros_like(D)
        out = blocks.new_zeros(36, size, B).index_add(
            1, self.sub_target, blocks[:, self.sub_select]
        )
        return D, self._group_matrix(out)


def _six(
    tl: torch.Tensor, tr: torch.Tensor, bl: torch.Tensor | None, br: torch.Tensor
) -> torch.Tensor:
    """A ``(6, 6, ...)`` matrix from its 3x3 blocks (``bl = None``: symmetric, ``tr^T``)."""
    bl = mt(tr) if bl is None else bl
    return torch.cat([torch.cat([tl, tr], dim=1), torch.cat([bl, br], dim=1)])
