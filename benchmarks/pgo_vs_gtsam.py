"""PoseGraph (model "se3") against GTSAM's Levenberg-Marquardt on the same random problems.

Measured side by side in one run: (1) 1024 windows of 7 poses, geoloc solving all windows in
one call against GTSAM looping over the windows; (2) one 10,000-node chain. Graph
construction is timed on both sides (geoloc: ``PoseGraph(...)`` from SE3 tensors; GTSAM:
``Pose3`` objects, factors and ``Values`` from 4x4 arrays). Both stop on the same relative
cost decrease. Each timing is the best of ``--repeats`` runs, the sides interleaved.

The headline ``windows_speedup`` / ``chain_speedup`` time the default ``optimize()``, which on
CPU without gradients runs the fused kernel (``*_backend`` in the JSON says which ran). The
torch backend is timed beside it with ``step_dtype=torch.float32`` (``*_torch_speedup``) and
with its float64 default (``*_torch_speedup_full_precision``). ``fused_compile_s`` is the
one-time numba compile or cache load, measured first and left out of every timed run.
``windows_speedup_2_threads`` times the default path again with 2 torch threads (the fused
kernel then splits the windows over 2 threads; graph construction's torch operations use
2 threads too). ``robust_*``: the windows again with 5% of the priors moved by about 1 m and
0.6 rad, Huber (k = 1.345) and Cauchy (k = 2.3849) on every prior, against GTSAM's
``noiseModel.Robust`` with the same ``mEstimator`` (default ``optimize()`` on both sides).
``max_rel_cost_gap`` covers every geoloc run against GTSAM. A PNG shows the cost per
iteration of both. The last line printed is one JSON object.

    .venv/bin/python benchmarks/pgo_vs_gtsam.py [--out DIR] [--device auto|cpu|cuda] [--smoke]

``--smoke`` runs the same comparison on a few small problems in seconds (a check that the
script works, its figures mean nothing).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.openmp import bound_spin_waiting

bound_spin_waiting()  # before torch loads: OpenMP threads spin only briefly (geoloc.openmp)

import gtsam
import matplotlib
import numpy as np
import pypose as pp
import torch

from geoloc.geometry import PoseGraph, consecutive_relative_poses, pose_to_matrix
from geoloc.geometry.lie import retract, se3_exp
from geoloc.geometry.posegraph import fused

matplotlib.use("Agg")
import matplotlib.pyplot as plt

TOL = 1e-12
W_PRIOR, W_EDGE, ALPHA = (4.0, 9.0), (16.0, 25.0), 1.0
# The classical scales, in sigmas: 95% efficiency on Gaussian residuals.
ROBUST_SCALES = {"huber": 1.345, "cauchy": 2.3849}
OUTLIER_FRACTION = 0.05
SMOKE = {"windows": 8, "chain": 50, "repeats": 1}
"""``--smoke``'s defaults: 8 windows and a 50-node chain, one run of each side."""


def random_problem(B: int, N: int, seed: int):
    g = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.randn(*shape, generator=g, dtype=torch.float64)

    gt = se3_exp(torch.cumsum(rand(B, N, 6) * 0.3, dim=1))
    prior = retract(gt, rand(B, N, 6) * 0.05)
    rel = retract(consecutive_relative_poses(pp.SE3(gt)).tensor(), rand(B, N - 1, 6) * 0.02)
    return pp.SE3(prior), pp.SE3(rel)


def with_outliers(prior: pp.LieTensor, fraction: float, seed: int) -> pp.LieTensor:
    """``prior`` with a random ``fraction`` of its poses moved by about 1 m and 0.6 rad."""
    g = torch.Generator().manual_seed(seed)
    x = prior.tensor().clone()
    hit = torch.rand(x.shape[:2], generator=g) < fraction
    kick = torch.randn(int(hit.sum()), 6, generator=g, dtype=x.dtype)
    kick = torch.cat([kick[:, :3] / kick[:, :3].norm(dim=1, keepdim=True), 0.35 * kick[:, 3:]], 1)
    x[hit] = retract(x[hit], kick)
    return pp.SE3(x)


def noise(w_t: float, w_r: float, robust: str | None = None):
    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([w_r**-0.5] * 3 + [w_t**-0.5] * 3))
    if robust is None:
        return base
    estimator = {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    }
    return gtsam.noiseModel.Robust.Create(estimator[robust].Create(ROBUST_SCALES[robust]), base)


def gtsam_window(prior_m: np.ndarray, rel_m: np.ndarray, pn, en):
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for i, m in enumerate(prior_m):
        pose = gtsam.Pose3(m)
        graph.add(gtsam.PriorFactorPose3(i, pose, pn))
        values.insert(i, pose)
    for i, m in enumerate(rel_m):
        graph.add(gtsam.BetweenFactorPose3(i, i + 1, gtsam.Pose3(m), en))
    return graph, values


def gtsam_params() -> gtsam.LevenbergMarquardtParams:
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(TOL)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(100)
    return params


def run_gtsam(prior_m: np.ndarray, rel_m: np.ndarray, robust: str | None = None):
    """Build and solve every window; returns poses (B, N, 4, 4), errors (B,), iterations (B,)."""
    pn, en = noise(*W_PRIOR, robust), noise(ALPHA * W_EDGE[0], ALPHA * W_EDGE[1])
    poses, errors, iterations = [], [], []
    for b in range(prior_m.shape[0]):
        graph, values = gtsam_window(prior_m[b], rel_m[b], pn, en)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam_params())
        result = optimizer.optimize()
        poses.append(result)
        errors.append(graph.error(result))
        iterations.append(optimizer.iterations())
    return poses, np.array(errors), np.array(iterations)


def gtsam_history(prior_m: np.ndarray, rel_m: np.ndarray) -> list[float]:
    pn, en = noise(*W_PRIOR), noise(ALPHA * W_EDGE[0], ALPHA * W_EDGE[1])
    graph, values = gtsam_window(prior_m, rel_m, pn, en)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam_params())
    history = [optimizer.error()]
    for _ in range(100):
        before = optimizer.error()
        optimizer.iterate()
        history.append(optimizer.error())
        if before - optimizer.error() <= TOL * before:
            break
    return history


def run_geoloc(
    prior: pp.LieTensor,
    rel: pp.LieTensor,
    model: str,
    step_dtype,
    backend: str = "auto",
    robust: str | None = None,
):
    graph = PoseGraph(
        prior, rel, model=model, alpha=ALPHA, prior_weights=W_PRIOR, edge_weights=W_EDGE,
        robust=robust, robust_scale=ROBUST_SCALES.get(robust),
    )  # fmt: skip
    poses, result = graph.optimize(tol=TOL, step_dtype=step_dtype, backend=backend)
    if prior.device.type == "cuda":
        torch.cuda.synchronize()
    return poses, result


def timed(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - start, out


def best_of(repeats: int, sides: dict) -> tuple[dict, dict]:
    """Interleave the sides ``repeats`` times; best time and last output of each."""
    best = {k: float("inf") for k in sides}
    outputs: dict = {}
    for _ in range(repeats):
        for name, (fn, args) in sides.items():
            seconds, outputs[name] = timed(fn, *args)
            best[name] = min(best[name], seconds)
    return best, outputs


def gtsam_matrices(values_list, N: int) -> np.ndarray:
    return np.stack([np.stack([v.atPose3(i).matrix() for i in range(N)]) for v in values_list])


def with_threads(threads: int, fn, *args):
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(before)


def compare(name, ours, ours_result, theirs, errors):
    mats = pose_to_matrix(ours).cpu().numpy()
    cost = ours_result.cost.cpu().numpy()
    return {
        f"{name}_max_pose_gap": float(np.abs(mats - theirs).max()),
        f"{name}_max_rel_cost_gap": float(np.max(np.abs(cost - errors) / errors)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir(), "geoloc_pgo_bench"))
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--windows", type=int, default=1024)
    parser.add_argument("--window-size", type=int, default=7)
    parser.add_argument("--chain", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--png", type=Path, default=None, help="default: OUT/pgo_convergence.png")
    parser.add_argument("--smoke", action="store_true", help="small problems, seconds: a check")
    args = parser.parse_args()
    if args.smoke:  # the same run with SMOKE's defaults; options given still win
        parser.set_defaults(**SMOKE)
        args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = "cuda" if args.device == "auto" and torch.cuda.is_available() else args.device
    device = "cpu" if device == "auto" else device
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.png or args.out / "pgo_convergence.png"

    report: dict = {
        "benchmark": "pgo_vs_gtsam",
        "smoke": args.smoke,
        "device": device if device == "cpu" else torch.cuda.get_device_name(),
        "cpu": platform.processor() or platform.machine(),
        "torch_threads": args.threads,
        "windows": args.windows,
        "window_size": args.window_size,
        "chain_nodes": args.chain,
        "tol_relative_cost": TOL,
        "repeats": args.repeats,
    }
    # One-time cost, outside every timed run: numba compiles the kernel, or loads it from
    # its cache (geoloc/geometry/posegraph/__pycache__) when an earlier process compiled it.
    report["fused_compile_s"] = fused.compile_kernel()
    report["fused_compile_note"] = "one-time compile or cache load, excluded from timed runs"
    figures: dict = {}
    for case, (B, N, seed) in {
        "windows": (args.windows, args.window_size, 0),
        "chain": (1, args.chain, 1),
    }.items():
        prior, rel = random_problem(B, N, seed)
        prior_m, rel_m = pose_to_matrix(prior).numpy(), pose_to_matrix(rel).numpy()
        prior_d, rel_d = pp.SE3(prior.tensor().to(device)), pp.SE3(rel.tensor().to(device))
        for backend in ("auto", "torch"):  # warm-up (allocator, CUDA context)
            run_geoloc(prior_d, rel_d, "se3", None, backend)
        best, out = best_of(
            args.repeats,
            {
                "gtsam": (run_gtsam, (prior_m, rel_m)),
                "geoloc": (run_geoloc, (prior_d, rel_d, "se3", None)),
                "torch": (run_geoloc, (prior_d, rel_d, "se3", torch.float32, "torch")),
                "torch_full": (run_geoloc, (prior_d, rel_d, "se3", None, "torch")),
            },
        )
        g_values, g_errors, g_iterations = out["gtsam"]
        theirs = gtsam_matrices(g_values, N)
        for side in ("geoloc", "torch", "torch_full"):
            poses, result = out[side]
            if not bool(result.converged.all()):
                raise RuntimeError(f"{case}/{side}: {result.status}")
            report.update(compare(f"{case}_{side}", poses, result, theirs, g_errors))
        report[f"{case}_backend"] = out["geoloc"][1].backend
        report[f"{case}_gtsam_s"] = best["gtsam"]
        report[f"{case}_geoloc_s"] = best["geoloc"]
        report[f"{case}_torch_s"] = best["torch"]
        report[f"{case}_torch_full_precision_s"] = best["torch_full"]
        report[f"{case}_speedup"] = best["gtsam"] / best["geoloc"]
        report[f"{case}_torch_speedup"] = best["gtsam"] / best["torch"]
        report[f"{case}_torch_speedup_full_precision"] = best["gtsam"] / best["torch_full"]
        report[f"{case}_iterations_geoloc_max"] = int(out["geoloc"][1].iterations.max())
        report[f"{case}_iterations_torch_max"] = int(out["torch_full"][1].iterations.max())
        report[f"{case}_iterations_gtsam_max"] = int(g_iterations.max())
        report[f"{case}_iterations_equal_fused_torch"] = bool(
            torch.equal(out["geoloc"][1].iterations, out["torch_full"][1].iterations)
        )
        count = min(B, 64)  # GTSAM's per-iteration history is re-run (untimed) on these
        ours_h = out["geoloc"][1].cost_history[:, :count].mean(1).cpu().numpy()
        histories = [gtsam_history(prior_m[b], rel_m[b]) for b in range(count)]
        length = max(len(h) for h in histories)
        theirs_h = np.mean([_pad(h, length) for h in histories], axis=0)
        figures[case] = (ours_h, theirs_h, count, N)
        if case == "windows":
            threaded = min(
                timed(with_threads, 2, run_geoloc, prior_d, rel_d, "se3", None)[0]
                for _ in range(args.repeats)
            )
            report["windows_geoloc_2_threads_s"] = threaded
            report["windows_speedup_2_threads"] = best["gtsam"] / threaded
            for label, backend in (("", "auto"), ("_torch", "torch")):
                seconds, (_, paper) = timed(run_geoloc, prior_d, rel_d, "paper", None, backend)
                report[f"windows_paper_model{label}_s"] = seconds
                report[f"windows_paper_model{label}_iterations_max"] = int(paper.iterations.max())
    report.update(robust_case(args, device))
    # The headline ratios time the default optimize() (the fused kernel here); the torch
    # backend's ratios are *_torch_speedup (float32 steps) and *_torch_speedup_full_precision.
    report["windows_speedup"] = report.pop("windows_speedup")
    report["chain_speedup"] = report.pop("chain_speedup")
    report["max_rel_cost_gap"] = max(v for k, v in report.items() if k.endswith("rel_cost_gap"))
    report["max_pose_gap"] = max(v for k, v in report.items() if k.endswith("pose_gap"))
    _plot(figures, png)
    report["png"] = str(png)
    print(json.dumps(report))


def robust_case(args, device: str) -> dict:
    """Huber and Cauchy priors on windows with outliers: geoloc's default path against GTSAM."""
    prior, rel = random_problem(args.windows, args.window_size, 2)
    prior = with_outliers(prior, OUTLIER_FRACTION, 3)
    prior_m, rel_m = pose_to_matrix(prior).numpy(), pose_to_matrix(rel).numpy()
    prior_d, rel_d = pp.SE3(prior.tensor().to(device)), pp.SE3(rel.tensor().to(device))
    report: dict = {"robust_outlier_fraction": OUTLIER_FRACTION}
    for kernel in ROBUST_SCALES:
        run_geoloc(prior_d, rel_d, "se3", None, "auto", kernel)  # warm-up
        best, out = best_of(
            args.repeats,
            {
                "gtsam": (run_gtsam, (prior_m, rel_m, kernel)),
                "geoloc": (run_geoloc, (prior_d, rel_d, "se3", None, "auto", kernel)),
            },
        )
        g_values, g_errors, g_iterations = out["gtsam"]
        poses, result = out["geoloc"]
        if not bool(result.converged.all()):
            raise RuntimeError(f"robust {kernel}: {result.status}")
        name = f"robust_{kernel}"
        report.update(
            compare(name, poses, result, gtsam_matrices(g_values, args.window_size), g_errors)
        )
        report[f"{name}_backend"] = result.backend
        report[f"{name}_gtsam_s"] = best["gtsam"]
        report[f"{name}_geoloc_s"] = best["geoloc"]
        report[f"{name}_speedup"] = best["gtsam"] / best["geoloc"]
        report[f"{name}_iterations_geoloc_max"] = int(result.iterations.max())
        report[f"{name}_iterations_gtsam_max"] = int(g_iterations.max())
    return report


def _pad(history: list[float], length: int) -> np.ndarray:
    h = np.array(history[:length])
    return np.concatenate([h, np.full(length - len(h), h[-1])])


def _plot(figures: dict, png: Path) -> None:
    """Relative gap to the best final cost, per iteration, for both solvers."""
    fig, axes = plt.subplots(1, len(figures), figsize=(5 * len(figures), 4))
    for ax, (case, (ours, theirs, count, N)) in zip(
        np.atleast_1d(axes), figures.items(), strict=True
    ):
        best = min(ours[-1], theirs[-1])
        for curve, style, label in ((ours, "o-", "geoloc PoseGraph"), (theirs, "s--", "GTSAM LM")):
            gap = np.maximum((curve - best) / best, 1e-17)
            ax.semilogy(np.arange(len(gap)), gap, style, label=label)
        what = f"{count} windows of {N} (mean cost)" if case == "windows" else f"{N}-node chain"
        ax.set_title(what)
        ax.set_xlabel("iteration")
        ax.set_ylabel("(cost - best final) / best final")
        ax.legend()
    fig.tight_layout()
    tmp = png.with_name(png.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    tmp.replace(png)
    plt.close(fig)


if __name__ == "__main__":
    main()
