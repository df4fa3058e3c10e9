"""Test-time PGO over whole sequences (``pgo.scope: sequence``), not clip by clip.

Conventions: a sequence of ``M`` frames evaluated with skip ``k`` splits into the ``k``
interleaved subsequences ``r, r + k, r + 2k, ...`` (:func:`geoloc.data.eval_windows`); each
becomes one chain: a prior on every frame (the network's global pose, the same one the
frame gets without PGO) and an edge for every consecutive pair ``(i, i + k)`` (a VO relative
pose ``T_{i,i+k}``), solved with :class:`geoloc.geometry.PoseGraph` (eq. 4 over the chain).

Where the edges come from: the evaluation tiling gives VO only inside its clips, so the pair
across the boundary of two consecutive clips has none. :func:`bridge_windows` adds one more
clip of ``steps`` frames per such boundary, centred on it (shifted to fit at the ends), and
the network runs on those too; every pair then lies in some clip, and its edge is the VO of
the *first* clip (tiling first, then bridges) that holds both frames. The cost is one more
network pass per clip boundary, about twice the network time of clip-scope evaluation; the
solve is one chain of ``M / k`` nodes per subsequence (block tridiagonal, linear in ``M``).

The same chains serve the fusion of map-refined poses with the network's
(:func:`geoloc.mapping.fusion.fuse_sequence`): :func:`vo_chains` gives each chain's frames and
VO edges (:func:`dataset_vo_chains` for every sequence of a dataset), :func:`metric_chains`
the edges in metres.

Which function to use: :func:`refine_scoped` (eq. 4 with a config's ``pgo`` section, either
scope; ``bridges`` from :func:`predict_bridges` for ``sequence``); :func:`bridge_windows` (the extra clips of one sequence);
:func:`refine_sequence` (one sequence's per-frame poses from its clips' predictions);
:func:`refine_dataset` (every sequence of a :class:`~geoloc.data.ClipDataset`, written back
into clip-shaped poses so :func:`geoloc.runtime.predict.assemble` picks them).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import pypose as pp
import torch

from geoloc.data import ClipDataset
from geoloc.geometry import PoseGraph, PoseGraphResult, compose, relative_pose
from geoloc.runtime.config import PGOConfig
from geoloc.runtime.predict import (
    ClipPredictions,
    GraphWeights,
    frame_weights,
    pose_graph_options,
    predict_clips,
    refine_with_pgo,
)

__all__ = [
    "ChainResults",
    "bridge_windows",
    "dataset_vo_chains",
    "metric_chains",
    "predict_bridges",
    "refine_dataset",
    "refine_scoped",
    "refine_sequence",
    "vo_chains",
]


@dataclass
class ChainResults:
    """What the chain solves did, one entry per chain (subsequence), as ``PoseGraphResult``'s
    per-window fields: ``iterations`` int64, ``cost``, ``converged`` bool, ``status``."""

    iterations: torch.Tensor
    cost: torch.Tensor
    converged: torch.Tensor
    status: list[str]

    @staticmethod
    def concatenate(parts: list[ChainResults]) -> ChainResults:
        return ChainResults(
            iterations=torch.cat([p.iterations for p in parts]),
            cost=torch.cat([p.cost for p in parts]),
            converged=torch.cat([p.converged for p in parts]),
            status=[s for p in parts for s in p.status],
        )


def _subsequences(length: int, skip: int) -> list[list[int]]:
    return [list(range(r, length, skip)) for r in range(skip)]


def _pairs(windows: list[list[int]]) -> set[tuple[int, int]]:
    return {(w[j], w[j + 1]) for w in windows for j in range(len(w) - 1)}


def bridge_windows(windows: list[list[int]], length: int, skip: int) -> list[list[int]]:
    """Extra clips so that every consecutive pair of every subsequence lies in some clip.

    ``windows``: the evaluation tiling of a sequence of ``length`` frames with ``skip``
    (frame indices, all of one length ``steps >= 2``). One bridge per uncovered pair, centred
    on it; a bridge that covers later uncovered pairs too serves them.
    """
    steps = len(windows[0])
    covered = _pairs(windows)
    bridges: list[list[int]] = []
    for sub in _subsequences(length, skip):
        for j in range(len(sub) - 1):
            if (sub[j], sub[j + 1]) in covered:
                continue
            start = min(max(j - steps // 2 + 1, 0), len(sub) - steps)
            bridge = sub[start : start + steps]
            bridges.append(bridge)
            covered |= _pairs([bridge])
    return bridges


def _edge_rows(windows: list[list[int]], chain: list[int]) -> torch.Tensor:
    """int64 ``(len(chain) - 1, 2)``: ``(window, slot)`` of the first window holding each pair."""
    first: dict[tuple[int, int], tuple[int, int]] = {}
    for c, w in enumerate(windows):
        for j in range(len(w) - 1):
            first.setdefault((w[j], w[j + 1]), (c, j))
    missing = [p for p in itertools.pairwise(chain) if p not in first]
    if missing:
        raise ValueError(f"no clip holds the consecutive frames {missing[0]}: no VO edge for it")
    return torch.tensor([first[p] for p in itertools.pairwise(chain)], dtype=torch.int64)


def vo_chains(
    relative_poses: pp.LieTensor, windows: list[list[int]], length: int, skip: int
) -> list[tuple[torch.Tensor, pp.LieTensor]]:
    """Each chain of a sequence of ``length`` frames (skip ``skip``): its frame indices
    ``(L,)`` int64 and the VO edges ``(L - 1,)`` between consecutive ones, each from the first
    of ``windows`` (the tiling's clips, then any bridges) holding both frames, whose network
    outputs are ``relative_poses`` ``(K, N-1)`` (network units)."""
    rel = relative_poses.tensor().detach()
    out = []
    for chain in _subsequences(length, skip):
        rows = (
            _edge_rows(windows, chain) if len(chain) > 1 else torch.zeros(0, 2, dtype=torch.int64)
        )
        out.append((torch.tensor(chain, dtype=torch.int64), pp.SE3(rel[rows[:, 0], rows[:, 1]])))
    return out


def metric_chains(
    chains: list[tuple[torch.Tensor, pp.LieTensor]],
    frame_poses: pp.LieTensor,
    to_world: Callable[[pp.LieTensor], pp.LieTensor],
) -> list[tuple[torch.Tensor, pp.LieTensor]]:
    """``chains`` (:func:`vo_chains`) with their edges in metres: the edge from frame ``a``
    is ``W(P_a)^-1 W(P_a T)``, ``P_a`` its network pose in ``frame_poses`` ``(M,)`` and ``W``
    ``to_world`` (the translation denormalization). With one scale for every axis (the
    default normalization) that is ``T`` with its translation scaled; with one per axis, the
    motion the network's chain implies between the two frames in the world."""
    P = frame_poses.tensor().detach()
    out = []
    for idx, edges in chains:
        if len(idx) < 2:
            out.append((idx, pp.SE3(edges.tensor().detach().double())))
            continue
        start = pp.SE3(P[idx[:-1]])
        end = compose(start, pp.SE3(edges.tensor().detach().to(P.dtype)))
        out.append((idx, relative_pose(to_world(start), to_world(end))))
    return out


def refine_sequence(
    global_poses: pp.LieTensor,
    relative_poses: pp.LieTensor,
    windows: list[list[int]],
    assignment: torch.Tensor,
    skip: int,
    pgo: PGOConfig,
    *,
    prior_weights: GraphWeights,
    edge_weights: GraphWeights,
) -> tuple[pp.LieTensor, ChainResults]:
    """Eq. (4) over each subsequence of one sequence: SE3 ``(M,)``, one pose per frame.

    ``global_poses`` ``(K, N)`` and ``relative_poses`` ``(K, N-1)`` are the network's
    outputs on ``windows`` (the tiling's clips, then any bridges); ``assignment`` ``(M, 2)``
    gives each frame's prior as ``(clip, slot)`` (the tiling's, as without PGO). ``pgo``: the
    config's section, shared by every chain; the weights are one ``(w_t, w_r)`` pair or one per
    pose of the clips, ``(K, N, 2)`` and ``(K, N-1, 2)``, picked for each prior and edge as the
    poses are.
    """
    weights = {"prior_weights": prior_weights, "edge_weights": edge_weights}
    for name, shape in (
        ("prior_weights", global_poses.shape[:2]),
        ("edge_weights", relative_poses.shape[:2]),
    ):
        w = weights[name]
        if isinstance(w, torch.Tensor) and tuple(w.shape) != (*shape, 2):
            raise ValueError(
                f"pgo.scope 'sequence': per-pose {name} must have one (w_t, w_r) pair per pose "
                f"of the clips, shape {(*shape, 2)}; got {tuple(w.shape)}"
            )
    glob, rel = global_poses.tensor(), relative_poses.tensor()
    length = int(assignment.shape[0])
    out = glob.new_empty(length, 7)
    parts = []
    for chain in _subsequences(length, skip):
        idx = torch.tensor(chain, dtype=torch.int64)
        rows = assignment[idx]
        edges = _edge_rows(windows, chain)
        pw, ew = weights["prior_weights"], weights["edge_weights"]
        graph = PoseGraph(
            pp.SE3(glob[rows[:, 0], rows[:, 1]][None]),
            pp.SE3(rel[edges[:, 0], edges[:, 1]][None]),
            prior_weights=pw[rows[:, 0], rows[:, 1]][None] if isinstance(pw, torch.Tensor) else pw,
            edge_weights=ew[edges[:, 0], edges[:, 1]][None] if isinstance(ew, torch.Tensor) else ew,
            **pose_graph_options(pgo),
        )
        poses, result = graph.optimize(max_iterations=pgo.max_iterations, tol=pgo.tol, warn=False)
        out[idx] = poses.tensor().detach()[0]
        parts.append(
            ChainResults(result.iterations, result.cost, result.converged, list(result.status))
        )
    return pp.SE3(out), ChainResults.concatenate(parts)


def _sequence_windows(dataset: ClipDataset) -> dict[int, list[int]]:
    """Sequence position -> the dataset indices of its clips, in order."""
    out: dict[int, list[int]] = {}
    for k in range(len(dataset)):
        out.setdefault(dataset.clip_indices(k)[0], []).append(k)
    return out


def predict_bridges(
    model: torch.nn.Module,
    dataset: ClipDataset,
    *,
    batch_size: int,
    device: torch.device | str = "cpu",
) -> ClipPredictions:
    """The network on every sequence's :func:`bridge_windows` (in sequence order)."""
    bridges = []
    for q, ks in _sequence_windows(dataset).items():
        windows = [dataset.clip_indices(k)[1] for k in ks]
        bridges += [
            (q, w) for w in bridge_windows(windows, len(dataset.sequences[q]), dataset.skip)
        ]
    if not bridges:
        n = dataset.steps
        empty = torch.empty(0, n, 7, dtype=torch.float64)
        return ClipPredictions(pp.SE3(empty), pp.SE3(empty[:, 1:]))
    return predict_clips(model, dataset.with_windows(bridges), batch_size=batch_size, device=device)


def _with_bridges(
    weights: GraphWeights,
    clips: list[int],
    bridge_log_scale: torch.Tensor | None,
    bridges: slice,
    name: str,
) -> GraphWeights:
    """One sequence's weights over its clips then its bridges: a pair as it is; per-pose
    weights of the tiling's ``clips``, then the bridges' own from their log-scales."""
    if not isinstance(weights, torch.Tensor):
        return weights
    if bridges.start == bridges.stop:
        return weights[clips]
    if bridge_log_scale is None:
        raise ValueError(f"per-pose {name} need the bridge clips' predicted log-scales")
    return torch.cat([weights[clips], frame_weights(bridge_log_scale[bridges])])


def refine_dataset(
    dataset: ClipDataset,
    clips: ClipPredictions,
    bridges: ClipPredictions,
    pgo: PGOConfig,
    *,
    prior_weights: GraphWeights,
    edge_weights: GraphWeights,
) -> tuple[pp.LieTensor, ChainResults]:
    """:func:`refine_sequence` for every sequence of ``dataset``: clip-shaped SE3 ``(K, N)``
    whose assigned entries hold the refined poses (the others keep the network's), so that
    :func:`geoloc.runtime.predict.assemble` gives each frame its chain's pose. ``pgo`` and the
    weights as :func:`refine_sequence`'s, per-pose weights (if any) for the poses of
    ``clips``: the bridges' come from their own predicted log-scales. ``bridges`` comes from
    :func:`predict_bridges`."""
    if clips.relative_poses is None or bridges.relative_poses is None:
        raise ValueError(
            "test-time PGO needs relative poses from a VO head; this model predicts none "
            "(use --no-pgo)"
        )
    glob = clips.global_poses.tensor()
    refined = glob.clone()
    assignment = dataset.eval_assignment()
    b = 0
    parts = []
    for q, ks in _sequence_windows(dataset).items():
        seq = dataset.sequences[q]
        windows = [dataset.clip_indices(k)[1] for k in ks]
        extra_windows = bridge_windows(windows, len(seq), dataset.skip)
        extra = len(extra_windows)
        rows = assignment[seq.name].clone()
        rows[:, 0] -= ks[0]  # clip indices within this sequence's windows
        g = torch.cat([glob[ks], bridges.global_poses.tensor()[b : b + extra]])
        r = torch.cat(
            [clips.relative_poses.tensor()[ks], bridges.relative_poses.tensor()[b : b + extra]]
        )
        span = slice(b, b + extra)
        weights = {
            "prior_weights": _with_bridges(
                prior_weights, ks, bridges.global_log_scale, span, "prior_weights"
            ),
            "edge_weights": _with_bridges(
                edge_weights, ks, bridges.relative_log_scale, span, "edge_weights"
            ),
        }
        poses, result = refine_sequence(
            pp.SE3(g),
            pp.SE3(r),
            windows + extra_windows,
            rows,
            dataset.skip,
            pgo,
            **weights,
        )
        b += extra
        full = assignment[seq.name]
        refined[full[:, 0], full[:, 1]] = poses.tensor()
        parts.append(result)
    return pp.SE3(refined), ChainResults.concatenate(parts)


def dataset_vo_chains(
    dataset: ClipDataset, clips: ClipPredictions, bridges: ClipPredictions
) -> dict[str, list[tuple[torch.Tensor, pp.LieTensor]]]:
    """Sequence name -> its :func:`vo_chains` (network units), from the network's outputs on
    ``dataset``'s clips and on the bridges :func:`predict_bridges` gave."""
    if clips.relative_poses is None or bridges.relative_poses is None:
        raise ValueError("VO chains need relative poses from a VO head; this model predicts none")
    rel_clips, rel_bridges = clips.relative_poses.tensor(), bridges.relative_poses.tensor()
    out = {}
    b = 0
    for q, ks in _sequence_windows(dataset).items():
        seq = dataset.sequences[q]
        windows = [dataset.clip_indices(k)[1] for k in ks]
        extra = bridge_windows(windows, len(seq), dataset.skip)
        rel = torch.cat([rel_clips[ks], rel_bridges[b : b + len(extra)]])
        b += len(extra)
        out[seq.name] = vo_chains(pp.SE3(rel), windows + extra, len(seq), dataset.skip)
    return out


def refine_scoped(
    pgo: PGOConfig,
    dataset: ClipDataset,
    clips: ClipPredictions,
    bridges: ClipPredictions | None,
    *,
    prior_weights: GraphWeights,
    edge_weights: GraphWeights,
) -> tuple[pp.LieTensor, PoseGraphResult | ChainResults]:
    """Clip-shaped refined poses ``(K, N)`` and the solver's per-window (clip or chain) record:
    :func:`~geoloc.runtime.predict.refine_with_pgo` for ``pgo.scope == "clip"``, else
    :func:`refine_dataset` (``bridges`` required)."""
    if pgo.scope == "clip":
        return refine_with_pgo(clips, pgo, prior_weights=prior_weights, edge_weights=edge_weights)
    if bridges is None:
        raise ValueError("pgo.scope 'sequence' needs the bridge clips' predictions")
    return refine_dataset(
        dataset, clips, bridges, pgo, prior_weights=prior_weights, edge_weights=edge_weights
    )
