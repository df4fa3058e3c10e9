"""PoseGraph internals: component-first algebra, analytic Jacobians, normal equations, solvers."""

from __future__ import annotations

import numpy as np
import pypose as pp
import pytest
import torch

from geoloc.geometry import compose, invert, lie
from geoloc.geometry.posegraph.blocksolve import node_sum, solve_block_tridiagonal, spd_solve
from geoloc.geometry.posegraph.lm import normal_equations
from geoloc.geometry.posegraph.residuals import (
    Linearization,
    endpoints,
    evaluate,
    linearize_at,
    paper_residual,
    se3_residual,
)
from geoloc.geometry.quaternion import quaternion_to_matrix

F64 = torch.float64


def tangents(n: int, scale: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xi = torch.randn(n, 6, generator=g, dtype=F64) * scale
    return lie.se3_log(lie.se3_exp(xi))  # rotation part within pi


def first(x: torch.Tensor) -> torch.Tensor:
    return x.movedim(-1, 0)


def last(x: torch.Tensor) -> torch.Tensor:
    return x.movedim(0, -1)


def close(a: torch.Tensor, b: torch.Tensor, atol: float) -> None:
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=atol, rtol=0)


@pytest.mark.parametrize("scale", [0.0, 1e-5, 0.05, 1.0, 3.0])
def test_component_first_layout_gives_the_public_functions_numbers(scale):
    # The solver calls the algebra with dim=0; test_lie.py and test_quaternion.py check the
    # default layout against GTSAM, scipy and autograd.
    xi = tangents(64, scale, 0)
    T, U = lie.se3_exp(xi), lie.se3_exp(tangents(64, 1.0, 1))
    close(last(lie.se3_exp(first(xi), 0)), T, 1e-15)
    close(last(lie.se3_log(first(T), 0)), lie.se3_log(T), 1e-15)
    close(
        last(lie.se3_compose(first(T), first(U), 0)), compose(pp.SE3(T), pp.SE3(U)).tensor(), 1e-15
    )
    close(last(lie.se3_inverse(first(T), 0)), invert(pp.SE3(T)).tensor(), 1e-15)
    R = quaternion_to_matrix(first(T[:, 3:]), 0).permute(2, 0, 1)
    close(R, quaternion_to_matrix(T[:, 3:]), 1e-15)
    K, L = lie.se3_right_jacobian_inverse_blocks(first(xi[:, :3]), first(xi[:, 3:]), dim=0)
    J = lie.se3_right_jacobian_inverse(xi)
    close(K.permute(2, 0, 1), J[:, :3, :3], 1e-15)
    close(L.permute(2, 0, 1), J[:, :3, 3:], 1e-15)
    close(J[:, 3:, :3], torch.zeros(64, 3, 3, dtype=F64), 0)
    close(J[:, 3:, 3:], J[:, :3, :3], 0)


@pytest.mark.parametrize("scale", [0.0, 1e-5, 0.05, 1.0, 3.0])
def test_transposed_jacobian_applied_to_vectors_is_the_matrix_product(scale):
    xi = tangents(64, scale, 2)
    u = torch.randn(64, 6, dtype=F64, generator=torch.Generator().manual_seed(3))
    top, bottom = lie.se3_right_jacobian_inverse_t(
        first(xi[:, :3]), first(xi[:, 3:]), first(u), dim=0
    )
    expected = (lie.se3_right_jacobian_inverse(xi).mT @ u[..., None]).squeeze(-1)
    close(last(torch.cat([top, bottom])), expected, 1e-12)


def test_rotation_vector_uses_the_w_positive_hemisphere():
    q = torch.tensor([[0.0, 0.0, 0.6, -0.8], [0.0, 0.0, -0.6, 0.8]], dtype=F64)
    phi = last(lie.so3_log(first(q), 0))
    np.testing.assert_allclose(phi.numpy(), [[0, 0, -2 * np.arctan2(0.6, 0.8)]] * 2, atol=1e-15)


def random_spd(batch: tuple[int, ...], s: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    M = torch.randn(*batch, s, s, generator=g, dtype=F64)
    return M @ M.mT + s * torch.eye(s, dtype=F64)


@pytest.mark.parametrize("s", [1, 6, 18])
def test_spd_solve(s):
    A = random_spd((5,), s, 0)
    b = torch.randn(5, s, 3, dtype=F64)
    x = spd_solve(A.permute(1, 2, 0), b.permute(1, 2, 0)).permute(2, 0, 1)
    np.testing.assert_allclose(x.numpy(), torch.linalg.solve(A, b).numpy(), atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 8, 9, 17, 40])  # <= 8: two-sided
@pytest.mark.parametrize("s", [6, 18])
def test_block_tridiagonal_solve_matches_dense(n, s):
    B = 3
    dense = random_spd((B,), n * s, n)
    band = torch.zeros(n * s, n * s, dtype=torch.bool)
    for i in range(n):
        for j in (i - 1, i, i + 1):
            if 0 <= j < n:
                band[i * s : (i + 1) * s, j * s : (j + 1) * s] = True
    H = dense * band
    H = H + n * s * torch.eye(n * s, dtype=F64)  # keep it positive definite after banding
    blocks = H.reshape(B, n, s, n, s).permute(0, 1, 3, 2, 4)
    D = torch.stack([blocks[:, i, i] for i in range(n)], dim=1)
    A = torch.stack(
        [torch.zeros(B, s, s, dtype=F64)] + [blocks[:, i, i - 1] for i in range(1, n)], dim=1
    )
    rhs = torch.randn(B, n, s, dtype=F64)
    x = solve_block_tridiagonal(D.permute(2, 3, 1, 0), A.permute(2, 3, 1, 0), rhs.permute(2, 1, 0))
    expected = torch.linalg.solve(H, rhs.reshape(B, -1))
    np.testing.assert_allclose(
        x.permute(2, 1, 0).reshape(B, -1).numpy(), expected.numpy(), atol=1e-10
    )


def problem(B: int, N: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    X = lie.se3_exp(torch.randn(B, N, 6, generator=g, dtype=F64) * 0.8)
    F = 2 * N - 1
    Z = lie.se3_exp(torch.randn(B, F, 6, generator=g, dtype=F64) * 0.8)
    w = torch.rand(6, F, 1, generator=g, dtype=F64) + 0.5
    return first(X).transpose(1, 2).contiguous(), first(Z).transpose(1, 2).contiguous(), w


def linearize(model: str, X, Z, w) -> Linearization:
    """Cost, gradient and Jacobians at ``X`` (smoothing 0.01, float64 steps)."""
    return linearize_at(evaluate(model, X, Z, w, 0.01), Z, 0.01, F64)


def residual_of_perturbation(model, X, Z, N):
    def r(delta: torch.Tensor) -> torch.Tensor:
        A, C = endpoints(lie.retract(X, delta, 0))
        if model == "se3":
            rho, phi, _ = se3_residual(lie.se3_inverse(Z, 0), A, C, N)
            return torch.cat([rho, phi])
        return paper_residual(Z, A, C, N)[0]

    return r


def dense_jacobian_from_blocks(lin, N, B):
    F = 2 * N - 1
    J = torch.zeros(6, F, B, 6, N, B, dtype=F64)

    def full(Jb):
        L = torch.zeros_like(Jb.K1) if Jb.L is None else Jb.L
        top = torch.cat([Jb.K1, L], dim=1)
        return torch.cat([top, torch.cat([torch.zeros_like(Jb.K2), Jb.K2], dim=1)])

    Jc, Ja = full(lin.jac_c), full(lin.jac_a)
    for b in range(B):
        for f in range(F):
            J[:, f, b, :, f if f < N else f - N + 1, b] += Jc[:, :, f, b]
            if f >= N:
                J[:, f, b, :, f - N, b] += Ja[:, :, f - N, b]
    return J


def gradient(lin, N):
    return node_sum(lin.grad_c[:, :N], lin.grad_c[:, N:], lin.grad_a)


@pytest.mark.parametrize("model", ["se3", "paper"])
@pytest.mark.parametrize("N", [2, 6, 9])
def test_analytic_jacobians_and_gradient_match_autograd(model, N):
    B = 2
    X, Z, w = problem(B, N, seed=N)
    lin = linearize(model, X, Z, w)
    r = residual_of_perturbation(model, X, Z, N)
    J_auto = torch.autograd.functional.jacobian(r, torch.zeros(6, N, B, dtype=F64))
    J = dense_jacobian_from_blocks(lin, N, B)
    np.testing.assert_allclose(J.numpy(), J_auto.numpy(), atol=1e-10)

    def cost(delta: torch.Tensor) -> torch.Tensor:
        rr = r(delta)
        if model == "se3":
            return (0.5 * w * rr * rr).sum()
        return (w * (torch.sqrt(rr * rr + 1e-4) - 0.01)).sum()

    grad = torch.autograd.functional.jacobian(cost, torch.zeros(6, N, B, dtype=F64))
    np.testing.assert_allclose(gradient(lin, N).numpy(), grad.numpy(), atol=1e-10)


@pytest.mark.parametrize("model", ["se3", "paper"])
@pytest.mark.parametrize("N", [2, 7, 12])
def test_assembled_normal_equations_give_the_dense_gauss_newton_step(model, N):
    B = 2
    X, Z, w = problem(B, N, seed=N + 1)
    lin = linearize(model, X, Z, w)
    D, A, g, _ = normal_equations(lin)
    step = solve_block_tridiagonal(D, A, -g)
    J = dense_jacobian_from_blocks(lin, N, B)
    curv = lin.curv.expand(6, 2 * N - 1, B)
    for b in range(B):
        Jb = J[:, :, b, :, :, b].permute(1, 0, 3, 2).reshape((2 * N - 1) * 6, N * 6)
        W = curv[:, :, b].T.reshape(-1)
        H = Jb.T @ (W[:, None] * Jb)
        expected = torch.linalg.solve(H, -gradient(lin, N)[:, :, b].T.reshape(-1))
        np.testing.assert_allclose(step[:, :, b].T.reshape(-1).numpy(), expected.numpy(), atol=1e-9)
