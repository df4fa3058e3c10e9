"""PoseGraph's fused CPU kernel: the same results as the torch path and GTSAM, and dispatch."""

from __future__ import annotations

import numpy as np
import pypose as pp
import pytest
import torch

from geoloc.geometry import PoseGraph, consecutive_relative_poses, pose_to_matrix
from geoloc.geometry.lie import retract
from geoloc.geometry.posegraph import ConvergenceWarning, fused
from tests.geometry.test_posegraph import (
    ALPHA,
    W_EDGE,
    W_PRIOR,
    random_problem,
    se3_graph,
    solve_with_gtsam,
)


def both(graph: PoseGraph, **kw):
    """``optimize`` on both backends: ``(poses, result)`` of torch, then of fused."""
    return graph.optimize(backend="torch", **kw), graph.optimize(backend="fused", **kw)


def assert_same_record(a, b, cost_rtol: float = 1e-12) -> None:
    assert torch.equal(a.iterations, b.iterations)
    assert torch.equal(a.converged, b.converged)
    assert a.status == b.status
    assert a.cost_history.shape == b.cost_history.shape
    np.testing.assert_allclose(b.cost.numpy(), a.cost.numpy(), rtol=cost_rtol)


@pytest.mark.parametrize("N", [2, 7, 30])
def test_se3_fused_matches_torch_and_gtsam(N):
    _, prior, rel = random_problem(6, N, seed=100 + N)
    graph = se3_graph(prior, rel)
    (Xt, rt), (Xf, rf) = both(graph)
    assert rt.backend == "torch" and rf.backend == "fused"
    assert rf.converged.all()
    assert_same_record(rt, rf)
    np.testing.assert_allclose(rf.cost_history.numpy(), rt.cost_history.numpy(), rtol=1e-10)
    expected, errors = solve_with_gtsam(
        prior, rel, alpha=ALPHA, prior_weights=W_PRIOR, edge_weights=W_EDGE
    )
    np.testing.assert_allclose(pose_to_matrix(Xf).numpy(), expected, atol=1e-6, rtol=0)
    np.testing.assert_allclose(rf.cost.numpy(), errors, rtol=1e-6)
    np.testing.assert_allclose(Xf.tensor().numpy(), Xt.tensor().numpy(), atol=1e-9, rtol=0)
    np.testing.assert_allclose(graph.cost(Xf).numpy(), rf.cost.numpy(), rtol=1e-12)


@pytest.mark.parametrize(("noise", "alpha"), [(0.05, ALPHA), (0.5, 10.0)])
def test_se3_many_windows_match_torch_and_gtsam(noise, alpha):
    # The noisy problem makes windows reject steps and stop at different iterations.
    B = 131
    _, prior, rel = random_problem(B, 5, noise=noise, seed=12)
    graph = PoseGraph(
        prior, rel, model="se3", alpha=alpha, prior_weights=W_PRIOR, edge_weights=W_EDGE
    )
    (Xt, rt), (Xf, rf) = both(graph)
    assert rf.converged.all()
    assert_same_record(rt, rf, cost_rtol=1e-10)
    if noise > 0.1:
        assert len(set(rf.iterations.tolist())) > 1
    np.testing.assert_allclose(Xf.tensor().numpy(), Xt.tensor().numpy(), atol=1e-8, rtol=0)
    some = [0, 1, B - 5, B - 1]
    expected, errors = solve_with_gtsam(
        pp.SE3(prior.tensor()[some]),
        pp.SE3(rel.tensor()[some]),
        alpha=alpha,
        prior_weights=W_PRIOR,
        edge_weights=W_EDGE,
    )
    np.testing.assert_allclose(pose_to_matrix(Xf).numpy()[some], expected, atol=1e-6, rtol=0)
    np.testing.assert_allclose(rf.cost.numpy()[some], errors, rtol=1e-6)


def test_paper_fused_matches_torch():
    _, prior, rel = random_problem(6, 7, seed=7)
    graph = PoseGraph(prior, rel, model="paper", alpha=2.0, prior_weights=(1.0, 3.0))
    (Xt, rt), (Xf, rf) = both(graph)
    # L1-like: the path to the optimum can differ by rounding; the optimum and record agree.
    assert rt.converged.all() and rf.converged.all()
    np.testing.assert_allclose(Xf.tensor().numpy(), Xt.tensor().numpy(), atol=1e-6, rtol=0)
    np.testing.assert_allclose(rf.cost.numpy(), rt.cost.numpy(), rtol=1e-9)
    np.testing.assert_allclose(rf.cost_history[:3].numpy(), rt.cost_history[:3].numpy(), rtol=1e-9)
    np.testing.assert_allclose(graph.cost(Xf).numpy(), rf.cost.numpy(), rtol=1e-12)


@pytest.mark.parametrize("model", ["se3", "paper"])
def test_float32_fused_matches_torch(model):
    _, prior, rel = random_problem(5, 7, seed=3, dtype=torch.float32)
    graph = PoseGraph(prior, rel, model=model, smoothing=1e-2)
    (Xt, rt), (Xf, rf) = both(graph)
    assert Xf.dtype == torch.float32 and rf.cost.dtype == torch.float32
    assert rf.cost_history.dtype == torch.float32
    assert rt.converged.all() and rf.converged.all()
    np.testing.assert_allclose(Xf.tensor().numpy(), Xt.tensor().numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(rf.cost.numpy(), rt.cost.numpy(), rtol=1e-4)


def test_long_chain_and_initial_estimate():
    _, prior, rel = random_problem(1, 300, seed=4)
    graph = se3_graph(prior, rel)
    kick = 0.2 * torch.randn(1, 300, 6, generator=torch.Generator().manual_seed(0))
    start = pp.SE3(retract(prior.tensor(), kick.double()))
    (Xt, rt), (Xf, rf) = both(graph, initial=start)
    assert rf.converged.all()
    assert_same_record(rt, rf, cost_rtol=1e-10)
    np.testing.assert_allclose(Xf.tensor().numpy(), Xt.tensor().numpy(), atol=1e-8, rtol=0)


@pytest.mark.parametrize("model", ["se3", "paper"])
def test_fused_reports_non_convergence_like_torch(model):
    _, prior, rel = random_problem(3, 7, noise=0.5, seed=20)
    graph = PoseGraph(prior, rel, model=model, alpha=10.0)
    with pytest.warns(ConvergenceWarning, match="3 of 3 windows did not converge"):
        (_, rt), (_, rf) = both(graph, max_iterations=1)
    assert rf.status == ["max_iterations reached"] * 3
    assert_same_record(rt, rf)


def test_exact_problem_stays_put():
    gt, _, _ = random_problem(2, 5, seed=5)
    graph = se3_graph(gt, consecutive_relative_poses(gt))
    (Xt, _), (Xf, rf) = both(graph)
    assert rf.converged.all() and float(rf.cost.max()) < 1e-20
    np.testing.assert_allclose(Xf.tensor().numpy(), gt.tensor().numpy(), atol=1e-12, rtol=0)
    np.testing.assert_allclose(Xt.tensor().numpy(), gt.tensor().numpy(), atol=1e-12, rtol=0)


@pytest.mark.parametrize("per_window", [False, True])
def test_threads_give_the_same_result(per_window):
    _, prior, rel = random_problem(9, 7, seed=6)
    Z = torch.cat([prior.tensor(), rel.tensor()], 1)
    # Per-window weights (and a kernel) check that each thread reads its windows' weights.
    w = torch.rand(9, 13, 1, generator=torch.Generator().manual_seed(0)).double() * 1.5 + 0.5
    w = w.repeat(1, 1, 6) if per_window else torch.ones(1, 13, 6)
    robust = ("huber", 0.1) if per_window else None
    out = [
        fused.optimize_chains("se3", Z, w, 1e-3, robust, prior.tensor(), 50, 1e-12, np.inf, t)
        for t in (1, 3)
    ]
    for a, b in zip(*out, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


# ---------------------------------------------------------------- dispatch


def test_auto_picks_fused_without_gradients_and_torch_with_them():
    _, prior, rel = random_problem(2, 7, seed=8)
    assert se3_graph(prior, rel).optimize()[1].backend == "fused"
    leaf = prior.tensor().clone().requires_grad_()
    graph = se3_graph(pp.SE3(leaf), rel)
    X, result = graph.optimize(step_tol=1e-12)
    assert result.backend == "torch"
    X.tensor().sum().backward()
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all()
    with torch.no_grad():
        assert graph.optimize()[1].backend == "fused"
    start = pp.SE3(prior.tensor().clone().requires_grad_())
    assert se3_graph(prior, rel).optimize(start)[1].backend == "torch"


def test_backend_argument_is_checked():
    _, prior, rel = random_problem(2, 7, seed=10)
    graph = se3_graph(prior, rel)
    assert graph.fused_unavailable() is None
    assert graph.optimize(backend="torch")[1].backend == "torch"
    with pytest.raises(ValueError, match=r"backend: expected one of .*'gpu'"):
        graph.optimize(backend="gpu")
    needs_grad = se3_graph(pp.SE3(prior.tensor().clone().requires_grad_()), rel)
    with pytest.raises(ValueError, match=r"gradient is needed \(prior requires grad\)"):
        needs_grad.optimize(backend="fused")


def test_float32_steps_run_on_torch_and_fused_refuses_them():
    _, prior, rel = random_problem(2, 7, seed=10)
    graph = se3_graph(prior, rel)
    assert "float32 steps" in graph.fused_unavailable(step_dtype=torch.float32)
    assert graph.fused_unavailable(step_dtype=torch.float64) is None
    assert graph.optimize(step_dtype=torch.float64)[1].backend == "fused"
    assert graph.optimize(step_dtype=torch.float32)[1].backend == "torch"
    with pytest.raises(ValueError, match=r"'fused' does not apply here: step_dtype=torch.float32"):
        graph.optimize(step_dtype=torch.float32, backend="fused")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_inputs_stay_on_torch():
    _, prior, rel = random_problem(2, 7, seed=11)
    graph = se3_graph(pp.SE3(prior.tensor().cuda()), pp.SE3(rel.tensor().cuda()))
    assert graph.optimize()[1].backend == "torch"
    with pytest.raises(ValueError, match=r"runs on CPU"):
        graph.optimize(backend="fused")
