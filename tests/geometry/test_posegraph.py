"""PoseGraph: the "se3" model against GTSAM, paper eq. (4), known answers, gradients, errors."""

from __future__ import annotations

import gtsam
import numpy as np
import pypose as pp
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geoloc.geometry import (
    PoseGraph,
    compose,
    consecutive_relative_poses,
    pose_errors,
    pose_to_logq,
    pose_to_matrix,
)
from geoloc.geometry.lie import retract, se3_exp
from geoloc.geometry.posegraph import ConvergenceWarning, lm
from tests.geometry.strategies import poses


def random_problem(
    B: int,
    N: int,
    *,
    noise: float = 0.05,
    step: float = 0.3,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
):
    """Ground truth ``(B, N)``, noisy priors and noisy edges."""
    g = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.randn(*shape, generator=g, dtype=torch.float64)

    gt = se3_exp(torch.cumsum(rand(B, N, 6) * step, dim=1))
    prior = retract(gt, rand(B, N, 6) * noise)
    rel = retract(consecutive_relative_poses(pp.SE3(gt)).tensor(), rand(B, N - 1, 6) * noise)
    return pp.SE3(gt.to(dtype)), pp.SE3(prior.to(dtype)), pp.SE3(rel.to(dtype))


def gtsam_noise(w_t: float, w_r: float) -> gtsam.noiseModel.Diagonal:
    """geoloc weights ``(w_t, w_r)`` (information) as GTSAM sigmas, rotation first."""
    return gtsam.noiseModel.Diagonal.Sigmas(
        np.array([1 / np.sqrt(w_r)] * 3 + [1 / np.sqrt(w_t)] * 3)
    )


def gtsam_graph(prior_m, rel_m, prior_noise, edge_noise):
    """One window's factor graph and initial values (the priors) from 4x4 matrices."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for i, m in enumerate(prior_m):
        pose = gtsam.Pose3(m)
        graph.add(gtsam.PriorFactorPose3(i, pose, prior_noise))
        values.insert(i, pose)
    for i, m in enumerate(rel_m):
        graph.add(gtsam.BetweenFactorPose3(i, i + 1, gtsam.Pose3(m), edge_noise))
    return graph, values


def gtsam_params(tol: float = 1e-14, max_iterations: int = 100) -> gtsam.LevenbergMarquardtParams:
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(tol)
    params.setAbsoluteErrorTol(tol)
    params.setMaxIterations(max_iterations)
    return params


def solve_with_gtsam(
    prior,
    rel,
    *,
    alpha=1.0,
    prior_weights=(1.0, 1.0),
    edge_weights=(1.0, 1.0),
    tol=1e-14,
):
    """Optimized 4x4 poses ``(B, N, 4, 4)`` and final errors ``(B,)`` window by window."""
    pm = pose_to_matrix(prior).numpy()
    rm = pose_to_matrix(rel).numpy()
    prior_noise = gtsam_noise(*prior_weights)
    edge_noise = gtsam_noise(alpha * edge_weights[0], alpha * edge_weights[1])
    out, errors = [], []
    for b in range(pm.shape[0]):
        graph, values = gtsam_graph(pm[b], rm[b], prior_noise, edge_noise)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam_params(tol)).optimize()
        out.append(np.stack([result.atPose3(i).matrix() for i in range(pm.shape[1])]))
        errors.append(graph.error(result))
    return np.stack(out), np.array(errors)


# ---------------------------------------------------------------- against GTSAM (model "se3")

W_PRIOR, W_EDGE, ALPHA = (2.0, 5.0), (3.0, 7.0), 1.5


def assert_same_poses(X: pp.LieTensor, expected: np.ndarray, atol: float = 1e-6) -> None:
    np.testing.assert_allclose(pose_to_matrix(X).numpy(), expected, atol=atol, rtol=0)


def se3_graph(prior, rel, **kw) -> PoseGraph:
    return PoseGraph(
        prior, rel, model="se3", alpha=ALPHA, prior_weights=W_PRIOR, edge_weights=W_EDGE, **kw
    )


def record_step_dtypes(monkeypatch: pytest.MonkeyPatch) -> list[torch.dtype]:
    """The dtype of every block system the torch backend's LM loop will solve."""
    seen: list[torch.dtype] = []
    solve = lm.solve_block_tridiagonal

    def spy(D: torch.Tensor, A: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
        seen.append(D.dtype)
        return solve(D, A, rhs)

    monkeypatch.setattr(lm, "solve_block_tridiagonal", spy)
    return seen


@pytest.mark.parametrize("N", [2, 7, 40])
@pytest.mark.parametrize("step_dtype", [None, torch.float32])
def test_se3_chain_matches_gtsam(N, step_dtype, monkeypatch):
    _, prior, rel = random_problem(4, N, seed=N)
    solved = record_step_dtypes(monkeypatch)
    X, result = se3_graph(prior, rel).optimize(step_dtype=step_dtype)
    expected, errors = solve_with_gtsam(
        prior, rel, alpha=ALPHA, prior_weights=W_PRIOR, edge_weights=W_EDGE
    )
    assert result.converged.all()
    assert_same_poses(X, expected)
    np.testing.assert_allclose(result.cost.numpy(), errors, rtol=1e-6)
    if step_dtype is None:
        assert result.backend == "fused" and not solved
    else:
        # Float32 steps run on the torch backend; cost, gradient and poses stay float64.
        assert result.backend == "torch" and set(solved) == {torch.float32}
        assert X.dtype == torch.float64 and result.cost.dtype == torch.float64


def test_se3_cost_is_gtsam_error_at_any_poses():
    gt, prior, rel = random_problem(2, 5, seed=2)
    graph = se3_graph(prior, rel)
    pm, rm, gm = (pose_to_matrix(P).numpy() for P in (prior, rel, gt))
    edge_noise = gtsam_noise(ALPHA * W_EDGE[0], ALPHA * W_EDGE[1])
    for b in range(2):
        g, _ = gtsam_graph(pm[b], rm[b], gtsam_noise(*W_PRIOR), edge_noise)
        values = gtsam.Values()
        for i in range(5):
            values.insert(i, gtsam.Pose3(gm[b, i]))
        assert float(graph.cost(gt)[b]) == pytest.approx(g.error(values), rel=1e-12)


@pytest.mark.slow
def test_10000_node_chain_is_one_call():
    _, prior, rel = random_problem(1, 10_000, seed=3)
    X, result = PoseGraph(prior, rel, model="se3").optimize()
    assert result.converged.all()
    expected, errors = solve_with_gtsam(prior, rel)
    assert_same_poses(X, expected)
    np.testing.assert_allclose(result.cost.numpy(), errors, rtol=1e-6)


# ---------------------------------------------------------------- paper eq. (4), model "paper"


def eq4_l1_objective(prior, rel, X, alpha, wp, we) -> torch.Tensor:
    """Paper eq. (4) written directly with geoloc.geometry (without D's constants)."""
    vp, vx = pose_to_logq(prior), pose_to_logq(X)
    chained = pose_to_logq(compose(pp.SE3(X.tensor()[:, :-1]), rel))
    nxt = vx[:, 1:]
    prior_term = wp[0] * (vp - vx)[..., :3].abs().sum((-1, -2)) + wp[1] * (vp - vx)[
        ..., 3:
    ].abs().sum((-1, -2))
    edge_term = we[0] * (nxt - chained)[..., :3].abs().sum((-1, -2)) + we[1] * (nxt - chained)[
        ..., 3:
    ].abs().sum((-1, -2))
    return prior_term + alpha * edge_term


def test_paper_cost_is_eq4_l1_up_to_the_smoothing():
    gt, prior, rel = random_problem(3, 6, seed=4)
    graph = PoseGraph(
        prior, rel, alpha=0.7, prior_weights=(2.0, 3.0), edge_weights=(1.5, 0.5), smoothing=1e-9
    )
    expected = eq4_l1_objective(prior, rel, gt, 0.7, (2.0, 3.0), (1.5, 0.5))
    np.testing.assert_allclose(graph.cost(gt).numpy(), expected.numpy(), rtol=1e-7)


def test_paper_optimum_is_a_minimum_of_eq4():
    _, prior, rel = random_problem(2, 5, seed=5)
    graph = PoseGraph(prior, rel, alpha=2.0)
    X, result = graph.optimize()
    assert result.converged.all()
    assert (result.cost < graph.cost(prior)).all()
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        d = torch.randn(2, 5, 6, generator=g, dtype=torch.float64) * 1e-3
        moved = pp.SE3(retract(X.tensor(), d))
        assert (graph.cost(moved) >= result.cost - 1e-12).all()


# ---------------------------------------------------------------- known answers, both models


@pytest.mark.parametrize("model", ["paper", "se3"])
def test_exact_edges_pull_noisy_priors_towards_the_truth(model):
    gt, prior, _ = random_problem(16, 7, noise=0.05, seed=6)
    exact = consecutive_relative_poses(gt)
    X, result = PoseGraph(prior, exact, model=model, alpha=4.0).optimize()
    assert result.converged.all()
    err_prior = pose_errors(prior, gt)
    err_opt = pose_errors(X, gt)
    assert err_opt[0].mean() < 0.8 * err_prior[0].mean()
    assert err_opt[1].mean() < 0.8 * err_prior[1].mean()


@pytest.mark.parametrize("model", ["paper", "se3"])
def test_alpha_zero_returns_the_priors(model):
    _, prior, rel = random_problem(3, 7, seed=7)
    X, result = PoseGraph(prior, rel, model=model, alpha=0.0).optimize()
    assert result.converged.all()
    np.testing.assert_allclose(X.tensor().numpy(), prior.tensor().numpy(), atol=1e-12)
    X, _ = PoseGraph(prior, rel, model=model, alpha=1e-7).optimize()
    np.testing.assert_allclose(pose_to_matrix(X).numpy(), pose_to_matrix(prior).numpy(), atol=1e-5)


@pytest.mark.parametrize("model", ["paper", "se3"])
def test_large_alpha_makes_the_trajectory_follow_the_edges(model):
    _, prior, rel = random_problem(3, 7, seed=8)
    X, result = PoseGraph(prior, rel, model=model, alpha=1e6).optimize()
    assert result.converged.all()
    np.testing.assert_allclose(
        pose_to_matrix(consecutive_relative_poses(X)).numpy(),
        pose_to_matrix(rel).numpy(),
        atol=1e-4,
    )


@pytest.mark.parametrize("model", ["paper", "se3"])
def test_batched_windows_equal_windows_solved_alone(model):
    _, prior, rel = random_problem(5, 7, seed=10)
    X, _ = PoseGraph(prior, rel, model=model).optimize()
    for b in (0, 3):
        Xb, _ = PoseGraph(
            pp.SE3(prior.tensor()[b : b + 1]), pp.SE3(rel.tensor()[b : b + 1]), model=model
        ).optimize()
        np.testing.assert_allclose(
            pose_to_matrix(Xb)[0].numpy(), pose_to_matrix(X)[b].numpy(), atol=1e-7
        )


@pytest.mark.parametrize("model", ["paper", "se3"])
def test_result_record(model):
    _, prior, rel = random_problem(4, 7, seed=11)
    graph = PoseGraph(prior, rel, model=model)
    X, result = graph.optimize()
    assert result.iterations.shape == (4,) and result.iterations.dtype == torch.int64
    assert result.converged.dtype == torch.bool and result.converged.all()
    assert result.status == ["converged"] * 4
    np.testing.assert_allclose(result.cost.numpy(), graph.cost(X).numpy(), rtol=1e-12)
    history = result.cost_history
    assert history.shape[1] == 4 and history.shape[0] == int(result.iterations.max()) + 1
    assert (history[1:] <= history[:-1]).all()
    np.testing.assert_allclose(history[0].numpy(), graph.cost(prior).numpy(), rtol=1e-12)


def test_float32_inputs_run_in_float32():
    _, prior, rel = random_problem(4, 7, seed=12)
    X64, _ = PoseGraph(prior, rel, model="se3").optimize()
    p32, r32 = pp.SE3(prior.tensor().float()), pp.SE3(rel.tensor().float())
    for model in ("se3", "paper"):
        X, result = PoseGraph(p32, r32, model=model).optimize()
        assert X.dtype == torch.float32 and result.cost.dtype == torch.float32
        assert result.converged.all()
    X, _ = PoseGraph(p32, r32, model="se3").optimize()
    np.testing.assert_allclose(pose_to_matrix(X).numpy(), pose_to_matrix(X64).numpy(), atol=1e-4)


def test_importable_from_the_package_root():
    from geoloc import PoseGraph as root_export

    assert root_export is PoseGraph


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    _, prior, rel = random_problem(8, 7, seed=13)
    X, _ = PoseGraph(prior, rel, model="se3").optimize()
    Xc, result = PoseGraph(
        pp.SE3(prior.tensor().cuda()), pp.SE3(rel.tensor().cuda()), model="se3"
    ).optimize()
    assert Xc.device.type == "cuda" and result.converged.all()
    np.testing.assert_allclose(Xc.tensor().cpu().numpy(), X.tensor().numpy(), atol=1e-9)


# ---------------------------------------------------------------- differentiability


@pytest.mark.parametrize("model, smoothing", [("se3", 1e-3), ("paper", 0.05)])
def test_gradcheck_through_the_optimum(model, smoothing):
    _, prior, rel = random_problem(1, 3, seed=14)

    def optimized(p: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        graph = PoseGraph(pp.SE3(p), pp.SE3(r), model=model, alpha=1.3, smoothing=smoothing)
        X, _ = graph.optimize(step_tol=1e-12, warn=False)
        return X.tensor()

    p = prior.tensor().clone().requires_grad_(True)
    r = rel.tensor().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(optimized, (p, r), atol=1e-6, rtol=1e-4, fast_mode=True)


def test_full_gradcheck_on_the_smallest_graph():
    _, prior, rel = random_problem(1, 2, seed=21)

    def optimized(p: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        X, _ = PoseGraph(pp.SE3(p), pp.SE3(r), model="se3", alpha=0.8).optimize(step_tol=1e-12)
        return X.tensor()

    p = prior.tensor().clone().requires_grad_(True)
    r = rel.tensor().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(optimized, (p, r), atol=1e-6, rtol=1e-4)


def test_windows_that_stop_early_do_not_poison_the_gradient():
    # Window 0 has zero cost and stops at once; the others take about 90 to 115 iterations. A
    # stopped window's damping used to keep doubling until it overflowed, its discarded
    # steps became NaN, and backward turned 0 * NaN into NaN gradients for every window.
    _, prior, rel = random_problem(4, 7, seed=5)
    p, q = prior.tensor().clone(), rel.tensor().clone()
    p[0] = torch.tensor([0, 0, 0, 0, 0, 0, 1.0], dtype=p.dtype)
    q[0] = p[0, :6]
    p.requires_grad_(True)
    graph = PoseGraph(pp.SE3(p), pp.SE3(q), model="paper", smoothing=1e-4)
    X, result = graph.optimize()
    assert result.all_converged and result.iterations[0] == 0
    assert int(result.iterations.max()) > 60
    X.tensor().sum().backward()
    assert torch.isfinite(p.grad).all()


# ---------------------------------------------------------------- bad input, non-convergence


def _bad(prior_t=None, rel_t=None, **kw):
    _, prior, rel = random_problem(2, 4, seed=16)
    P = pp.SE3(prior.tensor() if prior_t is None else prior_t(prior.tensor().clone()))
    R = pp.SE3(rel.tensor() if rel_t is None else rel_t(rel.tensor().clone()))
    return PoseGraph(P, R, **kw)


def _nan_first(x):
    x[0, 0, 0] = float("nan")
    return x


def _inf_first(x):
    x[1, 2, 5] = float("inf")
    return x


def _unnormalized(x):
    x[0, 1, 3:] *= 2
    return x


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(prior_t=_nan_first), "prior: 1 of .* NaN or infinite"),
        (dict(rel_t=_inf_first), "relative: 1 of .* NaN or infinite"),
        (dict(rel_t=lambda x: x[:, :2]), r"relative: expected batch shape \(2, 3\)"),
        (dict(prior_t=lambda x: x[:, :1], rel_t=lambda x: x[:, :0]), "at least 2 poses"),
        (dict(prior_t=lambda x: x[0]), r"prior: expected an SE3 batch of shape \(B, N\)"),
        (dict(prior_t=_unnormalized), "unit norm"),
        (dict(prior_weights=(-1.0, 1.0)), "prior_weights: translation weight must be positive"),
        (dict(prior_weights=(1.0, 0.0)), "prior_weights: rotation weight must be positive"),
        (dict(edge_weights=(1.0, -2.0)), "edge_weights: rotation weight must be non-negative"),
        (dict(edge_weights=(1.0,)), "edge_weights: expected a pair"),
        (dict(alpha=-0.5), "alpha: must be finite and >= 0"),
        (dict(alpha=float("nan")), "alpha: must be finite and >= 0"),
        (dict(model="gtsam"), "model: expected one of"),
        (dict(smoothing=0.0), "smoothing: must be finite and > 0"),
        (dict(rel_t=lambda x: x.float()), "relative: dtype/device"),
    ],
)
def test_bad_input_is_a_clear_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _bad(**kwargs)


def test_non_se3_input_is_rejected():
    _, prior, rel = random_problem(2, 4, seed=18)
    with pytest.raises(ValueError, match="prior: expected a pypose SE3 LieTensor"):
        PoseGraph(prior.tensor(), rel)


def test_bad_optimize_and_cost_arguments():
    _, prior, rel = random_problem(2, 4, seed=19)
    graph = PoseGraph(prior, rel)
    with pytest.raises(ValueError, match="max_iterations"):
        graph.optimize(max_iterations=0)
    with pytest.raises(ValueError, match="tol"):
        graph.optimize(tol=-1.0)
    with pytest.raises(ValueError, match="step_dtype"):
        graph.optimize(step_dtype=torch.int32)
    with pytest.raises(ValueError, match=r"initial: expected batch shape \(2, 4\)"):
        graph.optimize(pp.SE3(prior.tensor()[:1]))
    with pytest.raises(ValueError, match=r"poses: expected batch shape"):
        graph.cost(pp.SE3(prior.tensor()[:, :3]))


@pytest.mark.parametrize("model", ["paper", "se3"])
def test_non_convergence_is_reported(model):
    _, prior, rel = random_problem(3, 7, noise=0.5, seed=20)
    graph = PoseGraph(prior, rel, model=model, alpha=10.0)
    with pytest.warns(ConvergenceWarning, match="3 of 3 windows did not converge"):
        _, result = graph.optimize(max_iterations=1)
    assert not result.converged.any()
    assert result.status == ["max_iterations reached"] * 3
    assert (result.iterations == 1).all()


# ---------------------------------------------------------------- properties


@settings(max_examples=15)
@given(poses(), st.integers(0, 1000))
def test_se3_optimum_is_invariant_to_the_world_frame(G, seed):
    _, prior, rel = random_problem(2, 5, seed=seed)
    X, _ = PoseGraph(prior, rel, model="se3").optimize()
    moved_prior = compose(pp.SE3(G.tensor().expand(2, 5, 7)), prior)
    Xg, _ = PoseGraph(moved_prior, rel, model="se3").optimize()
    expected = compose(pp.SE3(G.tensor().expand(2, 5, 7)), X)
    np.testing.assert_allclose(
        pose_to_matrix(Xg).numpy(), pose_to_matrix(expected).numpy(), atol=1e-7
    )


@settings(max_examples=8)
@given(st.integers(0, 1000), st.floats(0.01, 100.0), st.sampled_from(["paper", "se3"]))
def test_optimum_never_costs_more_than_the_priors(seed, alpha, model):
    _, prior, rel = random_problem(2, 6, seed=seed, noise=0.2)
    graph = PoseGraph(prior, rel, model=model, alpha=alpha)
    _, result = graph.optimize()
    assert (result.cost <= graph.cost(prior) + 1e-12).all()
