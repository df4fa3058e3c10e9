"""Sequence-scope test-time PGO: bridge clips, chains against PoseGraph and GTSAM, and eval."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import gtsam
import numpy as np
import pypose as pp
import pytest
import torch

from geoloc.cli import main
from geoloc.data import eval_windows
from geoloc.geometry import PoseGraph, affine_translation, compose, pose_to_matrix, relative_pose
from geoloc.io import read_tum
from geoloc.runtime.config import PGOConfig
from geoloc.runtime.sequence_pgo import bridge_windows, metric_chains, refine_sequence, vo_chains
from geoloc.training.loop import train
from tests.workflow import SCENE, eval_argv, write_config


@pytest.mark.parametrize("length", [7, 8, 13, 14, 20, 23, 40])
@pytest.mark.parametrize("steps", [2, 3, 7])
@pytest.mark.parametrize("skip", [1, 2, 3])
def test_every_consecutive_pair_lies_in_some_clip(length: int, steps: int, skip: int) -> None:
    if length < steps * skip:
        pytest.skip("too short for the tiling")
    windows, _ = eval_windows(length, steps, skip)
    bridges = bridge_windows(windows, length, skip)
    pairs = {(w[j], w[j + 1]) for w in windows + bridges for j in range(steps - 1)}
    for r in range(skip):
        sub = list(range(r, length, skip))
        assert set(itertools.pairwise(sub)) <= pairs
    for b in bridges:  # each a clip of the tiling's kind: steps frames, skip apart
        assert len(b) == steps and all(j - i == skip for i, j in itertools.pairwise(b))
    # at most one bridge per boundary between the tiling's clips of a subsequence (none
    # where the shifted last clip already overlaps the one before)
    assert len(windows) - 2 * skip <= len(bridges) <= len(windows) - skip


def _predictions(length: int, steps: int, skip: int, seed: int = 0):
    """Clip outputs whose VO differs from clip to clip (so which clip gives an edge matters)."""
    g = torch.Generator().manual_seed(seed)
    windows, assignment = eval_windows(length, steps, skip)
    windows = windows + bridge_windows(windows, length, skip)
    K = len(windows)
    gt = pp.se3(torch.randn(length, 6, generator=g, dtype=torch.float64) * 0.3).Exp()
    glob = pp.se3(torch.randn(K, steps, 6, generator=g, dtype=torch.float64) * 0.05).Exp()
    glob = gt[torch.tensor(windows)] * glob
    idx = torch.tensor(windows)
    exact = gt[idx[:, :-1]].Inv() * gt[idx[:, 1:]]
    noise = pp.se3(torch.randn(K, steps - 1, 6, generator=g, dtype=torch.float64) * 0.05).Exp()
    return windows, torch.from_numpy(assignment), pp.SE3(glob), pp.SE3(exact * noise)


def _chain_rows(windows, assignment, chain):
    """``(clip, slot)`` of each frame's prior (the tiling's) and of each pair's first VO."""
    priors = [tuple(assignment[i].tolist()) for i in chain]
    edges = [
        next(
            (c, w.index(i))
            for c, w in enumerate(windows)
            if i in w and j in w and w.index(j) == w.index(i) + 1
        )
        for i, j in itertools.pairwise(chain)
    ]
    return priors, edges


def _chain(windows, assignment, glob, rel, chain):
    """The chain built by hand: tiling's prior of each frame, first clip's VO of each pair."""
    priors, edges = _chain_rows(windows, assignment, chain)
    return (
        pp.SE3(torch.stack([glob.tensor()[p] for p in priors])[None]),
        pp.SE3(torch.stack([rel.tensor()[e] for e in edges])[None]),
    )


@pytest.mark.parametrize("skip", [1, 2, 3])
def test_vo_chains_are_the_sequence_solves_chains(skip: int) -> None:
    length, steps = 23, 4
    windows, assignment, glob, rel = _predictions(length, steps, skip)
    chains = vo_chains(rel, windows, length, skip)
    assert [c.tolist() for c, _ in chains] == [list(range(r, length, skip)) for r in range(skip)]
    for idx, edges in chains:
        _, expected = _chain(windows, assignment, glob, rel, idx.tolist())
        torch.testing.assert_close(edges.tensor(), expected.tensor()[0], rtol=0, atol=0)


def test_metric_chains_scale_the_edges_as_the_poses() -> None:
    length, steps, skip = 11, 3, 1
    windows, assignment, glob, rel = _predictions(length, steps, skip)
    frames = pp.SE3(glob.tensor()[assignment[:, 0], assignment[:, 1]])
    chains = vo_chains(rel, windows, length, skip)
    shift = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)

    def to_world(P: pp.LieTensor) -> pp.LieTensor:
        return affine_translation(P, 2.5, shift)

    ((idx, edges),) = chains
    ((same, metric),) = metric_chains(chains, frames, to_world)
    assert torch.equal(same, idx)
    # one scale for all axes: the edge's rotation kept, its translation scaled
    torch.testing.assert_close(metric.tensor()[:, 3:], edges.tensor()[:, 3:])
    torch.testing.assert_close(metric.tensor()[:, :3], 2.5 * edges.tensor()[:, :3])
    # and in general the motion between the world poses the network's chain implies
    ends = compose(pp.SE3(frames.tensor()[idx[:-1]]), edges)
    expected = relative_pose(to_world(pp.SE3(frames.tensor()[idx[:-1]])), to_world(ends))
    torch.testing.assert_close(metric.tensor(), expected.tensor())


KW = {"alpha": 1.5, "prior_weights": (2.0, 5.0), "edge_weights": (3.0, 7.0)}
# The L1 model takes more LM iterations on a long chain than on a 7-frame window.
ITERS = {"max_iterations": 300}


def _refine(*args, prior_weights, edge_weights, **pgo):
    """:func:`refine_sequence` with the ``pgo`` section's keys given as keywords."""
    return refine_sequence(
        *args, PGOConfig(**pgo), prior_weights=prior_weights, edge_weights=edge_weights
    )


@pytest.mark.parametrize("model", ["paper", "se3"])
@pytest.mark.parametrize("skip", [1, 2])
def test_sequence_solve_is_the_posegraph_chain(model: str, skip: int) -> None:
    length, steps = 23, 4
    windows, assignment, glob, rel = _predictions(length, steps, skip)
    poses, result = _refine(glob, rel, windows, assignment, skip, model=model, **KW, **ITERS)
    assert poses.shape == (length, 7) and len(result.status) == skip
    assert bool(result.converged.all())
    for r in range(skip):
        chain = list(range(r, length, skip))
        prior, edges = _chain(windows, assignment, glob, rel, chain)
        expected, _ = PoseGraph(prior, edges, model=model, **KW).optimize(warn=False, **ITERS)
        torch.testing.assert_close(poses.tensor()[chain], expected.tensor()[0], rtol=0, atol=0)


@pytest.mark.parametrize("skip", [1, 2])
def test_per_pose_weights_are_picked_as_the_poses_are(skip: int) -> None:
    length, steps = 17, 4
    windows, assignment, glob, rel = _predictions(length, steps, skip, seed=5)
    g = torch.Generator().manual_seed(9)
    pw = torch.rand(len(windows), steps, 2, generator=g, dtype=torch.float64) * 5 + 0.1
    ew = torch.rand(len(windows), steps - 1, 2, generator=g, dtype=torch.float64) * 5 + 0.1
    poses, result = _refine(
        glob, rel, windows, assignment, skip, alpha=1.5, prior_weights=pw, edge_weights=ew, **ITERS
    )
    assert bool(result.converged.all())
    for r in range(skip):
        chain = list(range(r, length, skip))
        priors, edges = _chain_rows(windows, assignment, chain)
        graph = PoseGraph(
            pp.SE3(torch.stack([glob.tensor()[p] for p in priors])[None]),
            pp.SE3(torch.stack([rel.tensor()[e] for e in edges])[None]),
            alpha=1.5,
            prior_weights=torch.stack([pw[p] for p in priors])[None],
            edge_weights=torch.stack([ew[e] for e in edges])[None],
        )
        expected, _ = graph.optimize(warn=False, **ITERS)
        torch.testing.assert_close(poses.tensor()[chain], expected.tensor()[0], rtol=0, atol=0)
    # the same weight everywhere is the pair
    pair, _ = _refine(glob, rel, windows, assignment, skip, **KW, **ITERS)
    same, _ = _refine(
        glob,
        rel,
        windows,
        assignment,
        skip,
        alpha=KW["alpha"],
        prior_weights=torch.tensor(KW["prior_weights"], dtype=torch.float64).expand_as(pw),
        edge_weights=torch.tensor(KW["edge_weights"], dtype=torch.float64).expand_as(ew),
        **ITERS,
    )
    torch.testing.assert_close(same.tensor(), pair.tensor(), rtol=0, atol=1e-12)


def test_per_pose_weights_of_the_wrong_shape_are_refused() -> None:
    windows, assignment, glob, rel = _predictions(14, 4, 1)
    per_frame = torch.ones(len(windows) - 1, 4, 2, dtype=torch.float64)  # the bridges' missing
    with pytest.raises(ValueError, match=r"per-pose prior_weights must have one .* pair per pose"):
        _refine(glob, rel, windows, assignment, 1, **{**KW, "prior_weights": per_frame})


def test_sequence_solve_matches_gtsam_with_a_robust_prior() -> None:
    length, steps, skip, k = 19, 5, 1, 0.8
    windows, assignment, glob, rel = _predictions(length, steps, skip, seed=3)
    g = glob.tensor().clone()
    g[tuple(assignment[9].tolist())][:3] += 3.0  # one confused frame
    glob = pp.SE3(g)
    poses, _ = _refine(
        glob,
        rel,
        windows,
        assignment,
        skip,
        model="se3",
        robust="huber",
        robust_scale=k,
        max_iterations=200,
        tol=1e-14,
        **KW,
    )
    prior, edges = _chain(windows, assignment, glob, rel, list(range(length)))
    pm, em = pose_to_matrix(prior).numpy()[0], pose_to_matrix(edges).numpy()[0]

    def noise(w):
        base = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([1 / np.sqrt(w[1])] * 3 + [1 / np.sqrt(w[0])] * 3)
        )
        return base

    prior_noise = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(k), noise(KW["prior_weights"])
    )
    edge_noise = noise([KW["alpha"] * w for w in KW["edge_weights"]])
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for i, m in enumerate(pm):
        graph.add(gtsam.PriorFactorPose3(i, gtsam.Pose3(m), prior_noise))
        values.insert(i, gtsam.Pose3(m))
    for i, m in enumerate(em):
        graph.add(gtsam.BetweenFactorPose3(i, i + 1, gtsam.Pose3(m), edge_noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(200)
    solved = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    expected = np.stack([solved.atPose3(i).matrix() for i in range(length)])
    np.testing.assert_allclose(pose_to_matrix(poses).numpy(), expected, atol=1e-6, rtol=0)


@pytest.fixture(scope="module")
def run_dir(scene_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("seqpgo")
    cfg = write_config(tmp / "c.yaml", train={"max_steps": 2, "validate_every": 2})
    train(cfg, dataset="7scenes", root=scene_root, scene=SCENE, out=tmp / "run", progress=False)
    return tmp / "run"


def _eval(run_dir: Path, scene_root: Path, out: Path, *extra: str) -> dict:
    assert main(eval_argv(run_dir, scene_root, out, "--pgo", *extra)) == 0
    return json.loads((out / "metrics.json").read_text())


def test_eval_sequence_scope_and_robust_kernels(
    run_dir: Path, scene_root: Path, tmp_path: Path
) -> None:
    clip = _eval(run_dir, scene_root, tmp_path / "clip")
    _eval(run_dir, scene_root, tmp_path / "explicit", "--pgo-scope", "clip")
    assert clip["pgo"]["scope"] == "clip" and clip["pgo"]["robust"] is None
    for name in ("predictions/seq-03.txt",):  # clip scope: the same bytes either way
        assert (tmp_path / "clip" / name).read_bytes() == (
            tmp_path / "explicit" / name
        ).read_bytes()
    seq = _eval(run_dir, scene_root, tmp_path / "seq", "--pgo-scope", "sequence")
    assert seq["pgo"]["scope"] == "sequence" and seq["pgo"]["windows"] == 1  # one chain
    assert seq["frames"] == clip["frames"] == 14
    stamps, _ = read_tum(tmp_path / "seq" / "predictions" / "seq-03.txt", stamp_unit="frame")
    stamps_clip, _ = read_tum(tmp_path / "clip" / "predictions" / "seq-03.txt", stamp_unit="frame")
    assert stamps.tolist() == stamps_clip.tolist() == sorted(set(stamps.tolist()))
    assert seq["without_pgo"] == clip["without_pgo"]
    assert seq["median_translation_m"] != clip["median_translation_m"]  # the bridge edge acts
    robust = _eval(
        run_dir, scene_root, tmp_path / "rob", "--pgo-robust", "cauchy", "--pgo-robust-scale", "1"
    )
    assert robust["pgo"]["robust"] == "cauchy" and robust["pgo"]["robust_scale"] == 1.0
    rc = main(eval_argv(run_dir, scene_root, tmp_path / "bad", "--pgo", "--pgo-robust", "huber"))
    assert rc != 0


@pytest.mark.parametrize("per_pose", [False, True])
def test_refine_dataset_solves_each_sequence_of_a_split_on_its_own(per_pose: bool) -> None:
    """Two sequences in one dataset: each frame gets its own sequence's chain pose; per-pose
    weights come from the tiling's clips and the bridges' own log-scales."""
    from geoloc.data import ClipDataset
    from geoloc.runtime.predict import ClipPredictions, assemble, frame_weights
    from geoloc.runtime.sequence_pgo import refine_dataset
    from tests.data.test_clips import _fake_sequence

    steps, skip = 3, 2
    ds = ClipDataset(
        [_fake_sequence("a", 11), _fake_sequence("b", 14)], steps=steps, skip=skip, mode="eval"
    )
    bridge_ds = ds.with_windows(
        [
            (q, w)
            for q, seq in enumerate(ds.sequences)
            for w in bridge_windows(
                [ds.clip_indices(k)[1] for k in range(len(ds)) if ds.clip_indices(k)[0] == q],
                len(seq),
                skip,
            )
        ]
    )

    def outputs(d: ClipDataset, seed: int) -> ClipPredictions:
        g = torch.Generator().manual_seed(seed)
        n = len(d)
        glob = pp.se3(torch.randn(n, steps, 6, generator=g, dtype=torch.float64)).Exp()
        rel = pp.se3(torch.randn(n, steps - 1, 6, generator=g, dtype=torch.float64) * 0.1).Exp()
        scales = [
            torch.randn(n, m, 2, generator=g, dtype=torch.float64) for m in (steps, steps - 1)
        ]
        return ClipPredictions(pp.SE3(glob), pp.SE3(rel), *scales)

    def take(p: ClipPredictions, idx: list[int] | slice) -> ClipPredictions:
        assert p.relative_poses is not None
        return ClipPredictions(
            pp.SE3(p.global_poses.tensor()[idx]),
            pp.SE3(p.relative_poses.tensor()[idx]),
            None if p.global_log_scale is None else p.global_log_scale[idx],
            None if p.relative_log_scale is None else p.relative_log_scale[idx],
        )

    def weights(p: ClipPredictions) -> dict:
        if not per_pose:
            return KW
        assert p.global_log_scale is not None and p.relative_log_scale is not None
        return {
            "alpha": KW["alpha"],
            "prior_weights": frame_weights(p.global_log_scale),
            "edge_weights": frame_weights(p.relative_log_scale),
        }

    clips, bridges = outputs(ds, 0), outputs(bridge_ds, 1)
    w = weights(clips)
    refined, result = refine_dataset(
        ds,
        clips,
        bridges,
        PGOConfig(alpha=w["alpha"], **ITERS),
        prior_weights=w["prior_weights"],
        edge_weights=w["edge_weights"],
    )
    assert len(result.status) == 2 * skip  # one chain per subsequence of each sequence
    got = assemble(ds, refined)
    start = 0
    for q, seq in enumerate(ds.sequences):
        ks = [k for k in range(len(ds)) if ds.clip_indices(k)[0] == q]
        windows = [ds.clip_indices(k)[1] for k in ks]
        extra = bridge_windows(windows, len(seq), skip)
        rows = ds.eval_assignment()[seq.name].clone()
        rows[:, 0] -= ks[0]
        both = take(clips, ks).then(take(bridges, slice(start, start + len(extra))))
        assert both.relative_poses is not None
        want, _ = _refine(
            both.global_poses,
            both.relative_poses,
            windows + extra,
            rows,
            skip,
            **weights(both),
            **ITERS,
        )
        start += len(extra)
        assert got[seq.name].poses.shape == (len(seq), 7)
        torch.testing.assert_close(got[seq.name].poses.tensor(), want.tensor(), rtol=0, atol=0)
