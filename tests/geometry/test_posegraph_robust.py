"""PoseGraph's per-factor weights and robust prior kernels: GTSAM, direct formulas, gradients."""

from __future__ import annotations

import gtsam
import numpy as np
import pypose as pp
import pytest
import torch

from geoloc.geometry import (
    PoseGraph,
    compose,
    consecutive_relative_poses,
    pose_errors,
    pose_to_logq,
    pose_to_matrix,
)
from geoloc.geometry.lie import retract
from geoloc.geometry.posegraph.blocksolve import node_sum
from geoloc.geometry.posegraph.residuals import evaluate, linearize_at
from tests.geometry.test_posegraph import random_problem

F64 = torch.float64
KERNELS = ["huber", "cauchy"]


def random_weights(shape: tuple[int, ...], seed: int, low: float = 0.3) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return low + 3 * torch.rand(*shape, generator=g, dtype=F64)


def with_outliers(prior: pp.LieTensor, frames: list[tuple[int, int]], size: float = 1.0):
    """``prior`` with the frames ``(window, node)`` moved by ``size`` metres and radians."""
    x = prior.tensor().clone()
    kick = torch.tensor([size, -size, 0.5 * size, 0.6 * size, 0.0, -0.4 * size], dtype=x.dtype)
    for b, i in frames:
        x[b, i] = retract(x[b, i], kick)
    return pp.SE3(x)


# ---------------------------------------------------------------- GTSAM with per-factor noise


def sigmas(w: np.ndarray) -> gtsam.noiseModel.Diagonal:
    """geoloc's ``(w_t, w_r)`` as GTSAM sigmas, rotation first."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([w[1] ** -0.5] * 3 + [w[0] ** -0.5] * 3))


def gtsam_solve(prior, rel, wp, we, robust=None, k=1.0):
    """Per-window GTSAM solve with a noise model per factor: poses ``(B, N, 4, 4)``, errors ``(B,)``.

    ``wp`` ``(B, N, 2)``, ``we`` ``(B, N-1, 2)`` (edges' weights, alpha included), ``robust``:
    ``None`` or an ``mEstimator`` name wrapping every prior's diagonal model.
    """
    pm, rm = pose_to_matrix(prior).numpy(), pose_to_matrix(rel).numpy()
    B, N = pm.shape[:2]
    estimator = {
        None: None,
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    }[robust]
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-15)
    params.setAbsoluteErrorTol(1e-15)
    params.setMaxIterations(500)
    out, errors = [], []
    for b in range(B):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for i in range(N):
            noise = sigmas(wp[b, i])
            if estimator is not None:
                noise = gtsam.noiseModel.Robust.Create(estimator.Create(k), noise)
            graph.add(gtsam.PriorFactorPose3(i, gtsam.Pose3(pm[b, i]), noise))
            values.insert(i, gtsam.Pose3(pm[b, i]))
        for i in range(N - 1):
            graph.add(gtsam.BetweenFactorPose3(i, i + 1, gtsam.Pose3(rm[b, i]), sigmas(we[b, i])))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        out.append(np.stack([result.atPose3(i).matrix() for i in range(N)]))
        errors.append(graph.error(result))
    return np.stack(out), np.array(errors)


def assert_matches_gtsam(X, result, expected, errors, atol=1e-6):
    assert result.all_converged, result.status
    np.testing.assert_allclose(pose_to_matrix(X).numpy(), expected, atol=atol, rtol=0)
    np.testing.assert_allclose(result.cost.numpy(), errors, rtol=1e-6)


@pytest.mark.parametrize("backend", ["fused", "torch", "float32 steps"])
def test_per_factor_weights_match_gtsam_per_factor_sigmas(backend):
    B, N, alpha = 3, 7, 1.7
    _, prior, rel = random_problem(B, N, seed=30, noise=0.1)
    wp, we = random_weights((B, N, 2), 1), random_weights((B, N - 1, 2), 2)
    graph = PoseGraph(prior, rel, model="se3", alpha=alpha, prior_weights=wp, edge_weights=we)
    step = torch.float32 if backend == "float32 steps" else None
    X, result = graph.optimize(backend="torch" if step else backend, step_dtype=step)
    expected, errors = gtsam_solve(prior, rel, wp.numpy(), alpha * we.numpy())
    assert_matches_gtsam(X, result, expected, errors)


@pytest.mark.parametrize("robust", KERNELS)
@pytest.mark.parametrize("backend", ["fused", "torch", "float32 steps"])
def test_robust_priors_match_gtsam_robust_noise_models(robust, backend):
    B, N, alpha, k = 3, 7, 2.0, 1.5
    _, prior, rel = random_problem(B, N, seed=32, noise=0.1)
    prior = with_outliers(prior, [(0, 3), (1, 0), (2, 5), (2, 6)], size=0.8)
    wp, we = random_weights((B, N, 2), 3, low=4.0), random_weights((B, N - 1, 2), 4, low=20.0)
    graph = PoseGraph(
        prior, rel, model="se3", alpha=alpha, prior_weights=wp, edge_weights=we,
        robust=robust, robust_scale=k,
    )  # fmt: skip
    step = torch.float32 if backend == "float32 steps" else None
    X, result = graph.optimize(backend="torch" if step else backend, step_dtype=step)
    expected, errors = gtsam_solve(prior, rel, wp.numpy(), alpha * we.numpy(), robust, k)
    assert_matches_gtsam(X, result, expected, errors)
    # The outliers are beyond the kernel's scale: this is not the least-squares problem.
    plain, _ = PoseGraph(
        prior, rel, model="se3", alpha=alpha, prior_weights=wp, edge_weights=we
    ).optimize()
    assert np.abs(pose_to_matrix(plain).numpy() - expected).max() > 1e-2


@pytest.mark.parametrize("robust", KERNELS)
def test_robust_se3_cost_is_gtsam_error_at_any_poses(robust):
    B, N, k = 2, 5, 0.7
    gt, prior, rel = random_problem(B, N, seed=33, noise=0.3)
    wp, we = random_weights((B, N, 2), 5), random_weights((B, N - 1, 2), 6)
    graph = PoseGraph(
        prior, rel, model="se3", prior_weights=wp, edge_weights=we, robust=robust, robust_scale=k
    )
    estimator = {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    }
    pm, rm, gm = (pose_to_matrix(P).numpy() for P in (prior, rel, gt))
    for b in range(B):
        g, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for i in range(N):
            noise = gtsam.noiseModel.Robust.Create(
                estimator[robust].Create(k), sigmas(wp[b, i].numpy())
            )
            g.add(gtsam.PriorFactorPose3(i, gtsam.Pose3(pm[b, i]), noise))
            values.insert(i, gtsam.Pose3(gm[b, i]))
        for i in range(N - 1):
            g.add(
                gtsam.BetweenFactorPose3(i, i + 1, gtsam.Pose3(rm[b, i]), sigmas(we[b, i].numpy()))
            )
        assert float(graph.cost(gt)[b]) == pytest.approx(g.error(values), rel=1e-12)


# ---------------------------------------------------------------- model "paper": direct formulas


def paper_objective(prior, rel, X, alpha, wp, we, robust=None, k=1.0):
    """Eq. (4) with per-frame weights and a kernel on each prior's D, written directly."""
    vp, vx = pose_to_logq(prior), pose_to_logq(X)
    chained = pose_to_logq(compose(pp.SE3(X.tensor()[:, :-1]), rel))
    d_prior = (wp[..., :1] * (vp - vx)[..., :3].abs()).sum(-1) + (
        wp[..., 1:] * (vp - vx)[..., 3:].abs()
    ).sum(-1)
    gap = vx[:, 1:] - chained
    d_edge = (we[..., :1] * gap[..., :3].abs()).sum(-1) + (we[..., 1:] * gap[..., 3:].abs()).sum(-1)
    if robust == "huber":
        d_prior = torch.where(d_prior <= k, d_prior, k * (1 + torch.log(d_prior / k)))
    elif robust == "cauchy":
        d_prior = k * torch.atan(d_prior / k)
    return d_prior.sum(-1) + alpha * d_edge.sum(-1)


@pytest.mark.parametrize("robust", [None, *KERNELS])
def test_paper_cost_is_the_direct_formula(robust):
    B, N, alpha, k = 3, 6, 0.7, 0.4
    gt, prior, rel = random_problem(B, N, seed=34, noise=0.2)
    wp, we = random_weights((B, N, 2), 7), random_weights((B, N - 1, 2), 8)
    graph = PoseGraph(
        prior, rel, alpha=alpha, prior_weights=wp, edge_weights=we, smoothing=1e-9,
        robust=robust, robust_scale=None if robust is None else k,
    )  # fmt: skip
    expected = paper_objective(prior, rel, gt, alpha, wp, we, robust, k)
    np.testing.assert_allclose(graph.cost(gt).numpy(), expected.numpy(), rtol=1e-7)


@pytest.mark.parametrize("robust", [None, *KERNELS])
def test_paper_fused_matches_torch_with_weights_and_kernels(robust):
    B, N = 5, 7
    _, prior, rel = random_problem(B, N, seed=35, noise=0.1)
    prior = with_outliers(prior, [(0, 2), (3, 6)])
    wp, we = random_weights((B, N, 2), 9), random_weights((1, N - 1, 2), 10)
    graph = PoseGraph(
        prior, rel, alpha=1.5, prior_weights=wp, edge_weights=we, smoothing=1e-2,
        robust=robust, robust_scale=None if robust is None else 0.5,
    )  # fmt: skip
    Xt, rt = graph.optimize(backend="torch")
    Xf, rf = graph.optimize(backend="fused")
    assert rt.all_converged and rf.all_converged
    np.testing.assert_allclose(Xf.tensor().numpy(), Xt.tensor().numpy(), atol=1e-6, rtol=0)
    np.testing.assert_allclose(rf.cost.numpy(), rt.cost.numpy(), rtol=1e-9)
    np.testing.assert_allclose(graph.cost(Xf).numpy(), rf.cost.numpy(), rtol=1e-12)
    g = torch.Generator().manual_seed(0)  # a minimum: no small move lowers the cost
    for _ in range(10):
        moved = pp.SE3(retract(Xf.tensor(), 1e-4 * torch.randn(B, N, 6, generator=g, dtype=F64)))
        assert (graph.cost(moved) >= rf.cost - 1e-12).all()


@pytest.mark.parametrize("model", ["se3", "paper"])
@pytest.mark.parametrize("robust", KERNELS)
def test_analytic_gradient_with_a_kernel_and_per_window_weights(model, robust):
    B, N = 2, 6
    _, prior, rel = random_problem(B, N, seed=36, noise=0.4)
    X = prior.tensor().permute(2, 1, 0).contiguous()
    Z = torch.cat([retract(prior.tensor(), 0.3 * torch.ones(B, N, 6, dtype=F64)), rel.tensor()], 1)
    Z = Z.permute(2, 1, 0).contiguous()
    w = random_weights((6, 2 * N - 1, B), 11)
    kernel = (robust, 0.3)

    def cost(delta: torch.Tensor) -> torch.Tensor:
        return evaluate(model, retract(X, delta, 0), Z, w, 0.01, None, kernel).cost.sum()

    lin = linearize_at(evaluate(model, X, Z, w, 0.01, None, kernel), Z, 0.01, F64)
    g = node_sum(lin.grad_c[:, :N], lin.grad_c[:, N:], lin.grad_a)
    expected = torch.autograd.functional.jacobian(cost, torch.zeros(6, N, B, dtype=F64))
    np.testing.assert_allclose(g.numpy(), expected.numpy(), atol=1e-10)


# ---------------------------------------------------------------- the forms of the arguments


@pytest.mark.parametrize("model", ["se3", "paper"])
def test_a_pair_and_its_tensors_give_the_same_graph(model):
    B, N = 3, 7
    _, prior, rel = random_problem(B, N, seed=37)
    forms = [
        ((2.0, 0.5), (3.0, 4.0)),
        (torch.tensor([2.0, 0.5]), torch.tensor([[[3.0, 4.0]]])),
        (
            torch.tensor([2.0, 0.5], dtype=F64).expand(B, N, 2),
            torch.tensor([3.0, 4.0]).repeat(B, N - 1, 1),
        ),
    ]
    costs = []
    for wp, we in forms:
        graph = PoseGraph(prior, rel, model=model, prior_weights=wp, edge_weights=we)
        X, result = graph.optimize()
        costs.append((X.tensor(), result.cost))
    for X, cost in costs[1:]:
        torch.testing.assert_close(X, costs[0][0], atol=1e-12, rtol=0)
        torch.testing.assert_close(cost, costs[0][1], atol=0, rtol=1e-12)


def test_per_frame_weights_decide_which_prior_wins():
    # Two priors of one node-pair disagree; the edge is exact. The confident frame wins.
    gt, prior, _ = random_problem(1, 2, seed=38, noise=0.2)
    exact = consecutive_relative_poses(gt)
    for confident in (0, 1):
        wp = torch.ones(1, 2, 2, dtype=F64)
        wp[0, confident] = 1e4
        X, _ = PoseGraph(prior, exact, model="se3", alpha=1e4, prior_weights=wp).optimize()
        gap = pose_errors(pp.SE3(X.tensor()[:, confident]), pp.SE3(prior.tensor()[:, confident]))
        assert float(gap[0].max()) < 1e-3


# ---------------------------------------------------------------- constructed outlier


@pytest.mark.parametrize("model", ["se3", "paper"])
@pytest.mark.parametrize("robust", [None, *KERNELS])
def test_one_outlier_prior_is_pulled_back_by_exact_vo_with_a_kernel_only(model, robust):
    # Exact priors and exact VO except one frame per window, whose prior is 1.5 m and 0.6
    # log-q units off. "se3" (least squares) drags the outlier's neighbours along; "paper"
    # with alpha = 0.3 keeps the outlier where its prior is (its L1 prior outweighs its two
    # edges). With a kernel the outlier follows its neighbours' VO.
    gt, _, _ = random_problem(4, 7, seed=39)
    bad = [(0, 3), (1, 0), (2, 6), (3, 2)]
    prior = with_outliers(gt, bad)
    alpha, k = (4.0, 0.1) if model == "se3" else (0.3, 0.1)
    kernel = {"robust": robust, "robust_scale": None if robust is None else k}
    graph = PoseGraph(
        prior, consecutive_relative_poses(gt), model=model, alpha=alpha, smoothing=1e-4, **kernel
    )
    X, result = graph.optimize(max_iterations=500)
    assert result.all_converged
    t_err = pose_errors(X, gt)[0].amax(1)  # metres, worst frame per window
    t_plain = pose_errors(prior, gt)[0].amax(1)
    if robust is None:
        assert (t_err > 0.25 * t_plain).all()
    elif robust == "huber" and model == "se3":
        assert (t_err < 0.15 * t_plain).all()  # Huber bounds the pull, Cauchy removes it
    else:
        assert (t_err < 0.01 * t_plain).all()


def test_robust_paper_solves_start_from_least_squares_not_from_the_priors():
    # From the priors, the outlier's L1 prior sits at its kink and outweighs its two edges:
    # a local minimum of the robust objective too, which the default start avoids.
    gt, _, _ = random_problem(1, 7, seed=43)
    prior = with_outliers(gt, [(0, 3)])
    graph = PoseGraph(
        prior, consecutive_relative_poses(gt), alpha=0.3, robust="cauchy", robust_scale=0.1
    )
    stuck, _ = graph.optimize(prior)
    X, result = graph.optimize()
    assert float(pose_errors(stuck, gt)[0].max()) > 1.0
    assert float(pose_errors(X, gt)[0].max()) < 1e-3
    assert float(result.cost[0]) < float(graph.cost(stuck)[0])


# ---------------------------------------------------------------- gradients


@pytest.mark.parametrize(
    "model, robust, smoothing",
    [("se3", "cauchy", 1e-3), ("se3", "huber", 1e-3), ("paper", "cauchy", 0.05)],
)
def test_gradcheck_through_a_robust_weighted_optimum(model, robust, smoothing):
    # Finite differences of the optimum in the priors, the edges and the weights (torch
    # backend, unrolled). Huber's kink at x = k is avoided: no prior sits near it here.
    _, prior, rel = random_problem(1, 3, seed=40, noise=0.2)
    prior = with_outliers(prior, [(0, 1)], size=0.5)
    k = 0.8 if (model, robust) == ("se3", "cauchy") else 0.4  # 28 iterations, not 134

    def optimized(p, r, wp, we):
        graph = PoseGraph(
            pp.SE3(p), pp.SE3(r), model=model, alpha=1.3, prior_weights=wp, edge_weights=we,
            robust=robust, robust_scale=k, smoothing=smoothing,
        )  # fmt: skip
        X, result = graph.optimize(step_tol=1e-12, max_iterations=500, warn=False)
        assert result.backend == "torch"
        return X.tensor()

    inputs = (
        prior.tensor().clone(),
        rel.tensor().clone(),
        random_weights((1, 3, 2), 12),
        random_weights((1, 2, 2), 13),
    )
    inputs = tuple(x.requires_grad_(True) for x in inputs)
    # eps 1e-4: the reweighted steps converge linearly, and their last, damped steps are small
    # before the poses are exact to 1e-12, so differences at the default 1e-6 are noisy.
    assert torch.autograd.gradcheck(
        optimized, inputs, eps=1e-4, atol=1e-5, rtol=1e-3, fast_mode=True
    )


def test_weights_that_require_grad_run_on_torch_and_get_a_gradient():
    _, prior, rel = random_problem(2, 7, seed=41)
    s = torch.zeros(2, 7, 2, dtype=F64, requires_grad=True)  # predicted log-scales
    graph = PoseGraph(
        prior, rel, model="paper", prior_weights=torch.exp(-s), robust="huber", robust_scale=0.2
    )
    assert "prior_weights requires grad" in graph.fused_unavailable()
    X, result = graph.optimize()
    assert result.backend == "torch"
    X.tensor()[..., :3].sum().backward()
    assert s.grad is not None and torch.isfinite(s.grad).all() and s.grad.abs().sum() > 0
    with torch.no_grad():
        assert graph.optimize()[1].backend == "fused"


# ---------------------------------------------------------------- bad input


def _graph(**kw):
    _, prior, rel = random_problem(2, 4, seed=42)
    return PoseGraph(prior, rel, **kw)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (
            dict(prior_weights=torch.ones(2, 3, 2)),
            r"prior_weights: shape \(2, 3, 2\) does not broadcast to \(2, 4, 2\)",
        ),
        (
            dict(edge_weights=torch.ones(3)),
            r"edge_weights: shape \(3,\) does not broadcast to \(2, 3, 2\)",
        ),
        (dict(prior_weights=torch.ones(1, 2, 4, 2)), "does not broadcast"),
        (
            dict(prior_weights=torch.tensor([[1.0, 0.0]])),
            r"prior_weights: weights must be positive; the one at index \(0, 0, 1\) is 0",
        ),
        (
            dict(edge_weights=-torch.ones(2, 3, 2)),
            r"edge_weights: weights must be non-negative; .* is -1",
        ),
        (
            dict(prior_weights=torch.tensor([1.0, float("nan")])),
            "prior_weights: 8 of 16 weights are NaN or infinite",
        ),
        (dict(prior_weights=torch.ones(2, 4, 2, dtype=torch.bool)), "expected real weights"),
        (dict(prior_weights=[[1.0, 2.0]]), r"prior_weights: expected a pair .* or a torch.Tensor"),
        (dict(robust="tukey", robust_scale=1.0), "robust: expected None or one of"),
        (dict(robust="huber"), "robust_scale: required with robust='huber'"),
        (dict(robust_scale=1.0), "robust_scale: given"),
        (dict(robust="cauchy", robust_scale=0.0), "robust_scale: must be finite and > 0"),
        (dict(robust="cauchy", robust_scale="big"), "robust_scale: expected a number"),
    ],
)
def test_bad_weights_and_kernels_are_clear_value_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _graph(**kwargs)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_weights_and_kernels_match_cpu():
    _, prior, rel = random_problem(4, 7, seed=44, noise=0.2)
    wp, we = random_weights((4, 7, 2), 14), random_weights((4, 6, 2), 15)
    for model in ("se3", "paper"):
        kw = dict(model=model, prior_weights=wp, robust="cauchy", robust_scale=0.5)
        X, _ = PoseGraph(prior, rel, edge_weights=we, **kw).optimize()
        cuda = pp.SE3(prior.tensor().cuda()), pp.SE3(rel.tensor().cuda())
        Xc, result = PoseGraph(*cuda, edge_weights=we.cuda(), **kw).optimize()
        assert result.backend == "torch" and result.all_converged
        np.testing.assert_allclose(Xc.tensor().cpu().numpy(), X.tensor().numpy(), atol=1e-7)
