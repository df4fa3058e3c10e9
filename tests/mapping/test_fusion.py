"""Fusing refined poses with the network's over a sequence: the weight rule, unrefined frames
carried by VO from refined neighbours, a wrong refinement held off by the robust kernel."""

from __future__ import annotations

import math

import pypose as pp
import pytest
import torch

from geoloc.geometry import consecutive_relative_poses, pose_errors
from geoloc.geometry.lie import retract, se3_exp
from geoloc.mapping import FrameRefinement, FusionOptions, fuse_sequence, refine_and_fuse
from geoloc.mapping.fusion import prior_weights

M = 30


def _truth() -> pp.LieTensor:
    g = torch.Generator().manual_seed(0)
    steps = torch.zeros(M, 6, dtype=torch.float64)
    steps[:, 0] = 0.05  # 5 cm a frame along the camera's x
    steps[:, 3:] = 0.02 * torch.randn(M, 3, generator=g, dtype=torch.float64)
    return pp.SE3(se3_exp(steps.cumsum(0)))


def _noisy(P: pp.LieTensor, sigma_t: float, sigma_r_deg: float, seed: int) -> pp.LieTensor:
    g = torch.Generator().manual_seed(seed)
    n = torch.randn(*P.shape[:-1], 6, generator=g, dtype=torch.float64)
    n[..., :3] *= sigma_t
    n[..., 3:] *= math.radians(sigma_r_deg)
    return pp.SE3(retract(P.tensor(), n))


def _frame(pose: pp.LieTensor, refined: bool, inliers: int = 0) -> FrameRefinement:
    return FrameRefinement(
        pose, pose, refined, None if refined else "too few inliers", 0, inliers, 0.5, 1.0, (), {}
    )


def _chain(truth: pp.LieTensor, seed: int = 5):
    edges = _noisy(consecutive_relative_poses(truth[None])[0], 0.003, 0.1, seed)
    return [(torch.arange(len(truth)), edges)]


def test_the_weight_rule() -> None:
    o = FusionOptions()
    pose = _truth()[0]
    frames = [_frame(pose, True, 50), _frame(pose, True, 200), _frame(pose, True, 10_000)]
    frames.append(_frame(pose, False, 30))
    w = prior_weights(frames, o)
    ref = torch.tensor([0.02**-2, math.radians(0.5) ** -2], dtype=torch.float64)
    torch.testing.assert_close(w[0], ref)  # 2 cm, 0.5 deg at 50 inliers
    torch.testing.assert_close(w[1], 4 * ref)  # sigmas halve at four times the inliers
    torch.testing.assert_close(w[2], o.max_gain * ref)  # capped
    net = torch.tensor([0.3**-2, math.radians(10.0) ** -2], dtype=torch.float64)
    torch.testing.assert_close(w[3], net)  # the network's, whatever its inliers
    own = prior_weights(frames, o, torch.tensor([[1.0, 5.0]] * 4, dtype=torch.float64))
    torch.testing.assert_close(own[3], torch.tensor([1.0, math.radians(5.0) ** -2]).double())
    torch.testing.assert_close(own[0], ref)
    with pytest.raises(ValueError, match=r"network_sigmas: expected \(4, 2\)"):
        prior_weights(frames, o, torch.ones(3, 2))
    with pytest.raises(ValueError, match=r"fusion\.vo_sigma_m: must be finite and > 0"):
        FusionOptions(vo_sigma_m=0.0)


def test_unrefined_frames_are_carried_from_refined_neighbours() -> None:
    truth = _truth()
    network = _noisy(truth, 0.3, 10.0, seed=1)
    refined = _noisy(truth, 0.01, 0.3, seed=2)
    frames = [
        _frame(refined[i], True, 80) if i % 5 == 0 else _frame(network[i], False) for i in range(M)
    ]
    fused = fuse_sequence(network, _chain(truth), frames)
    assert fused.status == ["converged"]
    assert fused.sources == ["refined" if i % 5 == 0 else "network" for i in range(M)]
    t, r = pose_errors(fused.poses, truth)
    unrefined = torch.tensor([i % 5 != 0 for i in range(M)])
    t_net, _ = pose_errors(network, truth)
    assert float(t_net[unrefined].median()) > 0.2
    assert float(t[unrefined].max()) < 0.05 and float(r[unrefined].max()) < 1.5
    # a refined frame stays where the map put it, within its few centimetres
    t_ref, _ = pose_errors(refined, truth)
    assert float(t[~unrefined].max()) < max(0.03, 1.5 * float(t_ref[~unrefined].max()))


def test_a_wrong_refinement_loses_its_pull() -> None:
    truth = _truth()
    network = _noisy(truth, 0.3, 10.0, seed=3)
    refined = _noisy(truth, 0.01, 0.3, seed=4)
    wrong = refined.tensor().clone()
    wrong[12, :3] += torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)  # a look-alike, 1 m off
    frames = [
        _frame(pp.SE3(wrong[i]), True, 150) if i % 3 == 0 else _frame(network[i], False)
        for i in range(M)
    ]
    robust = fuse_sequence(network, _chain(truth), frames)
    plain = fuse_sequence(network, _chain(truth), frames, FusionOptions(robust=None))
    t_robust, _ = pose_errors(robust.poses, truth)
    t_plain, _ = pose_errors(plain.poses, truth)
    near = torch.tensor([10, 11, 13, 14])
    assert float(t_plain[near].max()) > 0.1  # without the kernel it drags its neighbours
    assert float(t_robust[near].max()) < 0.04
    assert float(t_robust[12]) < 0.05  # and is itself put back by them


def test_chains_are_checked() -> None:
    truth = _truth()
    frames = [_frame(truth[i], False) for i in range(M)]
    (idx, edges), *_ = _chain(truth)
    with pytest.raises(ValueError, match="frame 29 is in 0 chains"):
        fuse_sequence(truth, [(idx[:-1], edges[:-1])], frames)
    with pytest.raises(ValueError, match="a chain of 30 frames needs 29 VO edges"):
        fuse_sequence(truth, [(idx, edges[:-1])], frames)
    with pytest.raises(ValueError, match="refinements: 29 for 30"):
        fuse_sequence(truth, [(idx, edges)], frames[:-1])
    # interleaved chains (skip 2) and a lone frame solve independently
    even, odd = torch.arange(0, M, 2), torch.arange(1, M - 1, 2)
    chains = []
    for c in (even, odd):
        chains.append((c, consecutive_relative_poses(truth[c][None])[0]))
    chains.append((torch.tensor([M - 1]), pp.SE3(torch.zeros(0, 7, dtype=torch.float64))))
    fused = fuse_sequence(truth, chains, frames)
    assert fused.status == ["converged", "converged", "single frame"]
    torch.testing.assert_close(fused.poses.tensor(), truth.tensor(), atol=1e-6, rtol=0)


def test_passes_refine_again_from_the_fused_poses() -> None:
    truth = _truth()
    network = _noisy(truth, 0.3, 10.0, seed=6)
    measured = _noisy(truth, 0.01, 0.3, seed=7)

    def refine(i: int, prior: pp.LieTensor) -> FrameRefinement:
        # a map that refines a frame only from a prior within 10 cm of the truth
        t, _ = pose_errors(prior, truth[i])
        return _frame(measured[i], True, 80) if float(t) < 0.1 else _frame(prior, False)

    first = [
        _frame(measured[i], True, 80) if i % 5 == 0 else refine(i, network[i]) for i in range(M)
    ]
    assert sum(r.refined for r in first) < M // 2
    done = refine_and_fuse(refine, first, network, _chain(truth))
    assert done.refined_after_pass == [sum(r.refined for r in first), M]
    assert all(r.refined for r in done.refinements)
    # every frame refined: each keeps its measured pose, not the graph's
    torch.testing.assert_close(done.poses.tensor(), measured.tensor(), atol=0, rtol=0)
    once = refine_and_fuse(refine, first, network, _chain(truth), FusionOptions(passes=1))
    assert once.refined_after_pass == [sum(r.refined for r in first)]
    graph = fuse_sequence(network, _chain(truth), first)
    for i, r in enumerate(first):
        want = (measured if r.refined else graph.poses)[i]
        torch.testing.assert_close(once.poses[i].tensor(), want.tensor(), atol=0, rtol=0)
    with pytest.raises(ValueError, match=r"fusion\.passes: must be >= 1, got 0"):
        FusionOptions(passes=0)
