"""Predicting every frame of a set of sequences once, with optional test-time PGO (eq. 4).

Conventions: the network runs on the clips of a ``ClipDataset(mode="eval")``; its
``eval_assignment()`` says which ``(clip, slot)`` gives each frame its prediction, so every
frame gets exactly one pose. Poses stay in the dataset's (possibly translation-normalized)
frame here; callers denormalize with ``scene.denormalize``. Test-time PGO refines each clip's
global poses with its own VO edges fixed (:class:`geoloc.geometry.PoseGraph`, model ``"paper"``:
``sum_i D(P_i, P'_i) + alpha sum_i D(P'_{i+1}, P'_i T_{i,i+1})``) before frames are picked.

Weights of eq. (4) (:func:`pgo_weights`): ``pgo.prior_weights`` and ``pgo.edge_weights`` when the
config gives them, else the learnt ones: ``(e^-beta, e^-gamma)`` of ``L_g`` for the priors and of
``L_joint`` (or ``L_vo`` without it) for the edges. A model trained with ``model.uncertainty``
weighs by its predicted scales instead (:func:`per_frame_weights`, ``pgo.per_frame_weights``,
on by default for such a model): each frame's prior by ``(e^-s_t, e^-s_r)`` of its global pose
and each VO edge by those of the VO head's relative pose; :func:`pgo_weights` gives ``None``
for such a term and :func:`resolve_weights` the ``(K, N, 2)`` and ``(K, N-1, 2)`` tensors. With
``pgo.per_frame_weights: false`` a term without a learnt pair (``L_g``, ``L_vo``) gets one
pair, ``(e^-mean s_t, e^-mean s_r)`` over the poses refined (:func:`scale_weights`).

Uncertainty: with ``model.uncertainty`` the clips carry each pose's log-scales
``[s_t, s_r]`` (``ClipPredictions.global_log_scale``, ``relative_log_scale``) and every
:class:`SequencePrediction` its frames' (``log_scale``), picked as the poses are.

Which function to use: :func:`predict_clips` (raw per-clip outputs); :func:`resolve_pgo` (on or
off), :func:`pgo_weights`, :func:`per_frame_weights`, :func:`resolve_weights` and
:func:`refine_with_pgo`; :func:`assemble` (per-sequence poses;
:func:`frame_poses` for one assignment); :func:`predict_sequences` does it all without PGO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import pypose as pp
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from geoloc.data import ClipDataset
from geoloc.geometry import PoseGraph, PoseGraphResult
from geoloc.io import StampUnit
from geoloc.runtime.config import Config, PGOConfig

__all__ = [
    "ClipPredictions",
    "SequencePrediction",
    "assemble",
    "frame_poses",
    "per_frame_weights",
    "pgo_weights",
    "pose_graph_options",
    "predict_clips",
    "predict_sequences",
    "refine_with_pgo",
    "resolve_pgo",
    "resolve_weights",
    "scale_weights",
]

Weights = tuple[float, float]
#: what PoseGraph takes: one pair, or a tensor of pairs per window and frame (or edge)
GraphWeights = tuple[float, float] | torch.Tensor


@dataclass
class ClipPredictions:
    """Per-clip network outputs: ``global_poses`` SE3 ``(K, N)``, ``relative_poses`` ``(K, N-1)``;
    the log-scales ``(K, N, 2)``, ``(K, N-1, 2)`` of a model with uncertainty, else ``None``."""

    global_poses: pp.LieTensor
    relative_poses: pp.LieTensor | None
    global_log_scale: torch.Tensor | None = None
    relative_log_scale: torch.Tensor | None = None

    def then(self, more: ClipPredictions) -> ClipPredictions:
        """These clips followed by ``more`` (what one has, the other must have too)."""

        def cat(a: torch.Tensor | None, b: torch.Tensor | None, what: str) -> torch.Tensor | None:
            if (a is None) != (b is None):
                raise ValueError(f"clip predictions to join: {what} in one and not the other")
            return None if a is None or b is None else torch.cat([a, b])

        rel = cat(
            None if self.relative_poses is None else self.relative_poses.tensor(),
            None if more.relative_poses is None else more.relative_poses.tensor(),
            "relative poses",
        )
        return ClipPredictions(
            pp.SE3(torch.cat([self.global_poses.tensor(), more.global_poses.tensor()])),
            None if rel is None else pp.SE3(rel),
            cat(self.global_log_scale, more.global_log_scale, "global log-scales"),
            cat(self.relative_log_scale, more.relative_log_scale, "relative log-scales"),
        )


@dataclass
class SequencePrediction:
    """One pose per frame of a sequence, with the ground truth and stamps of those frames, and
    the log-scales ``(M, 2)`` of those poses when the model predicts them."""

    name: str
    poses: pp.LieTensor
    ground_truth: pp.LieTensor
    stamps: torch.Tensor
    stamp_unit: StampUnit
    log_scale: torch.Tensor | None = None


@torch.no_grad()
def predict_clips(
    model: nn.Module, dataset: Dataset, *, batch_size: int, device: torch.device | str = "cpu"
) -> ClipPredictions:
    """Run ``model`` (in eval mode; its mode is restored) over every clip of ``dataset``.

    ``dataset[k]["images"]`` is clip ``k``, ``float32 (N, 3, H, W)`` (a :class:`ClipDataset`).
    """
    was_training = model.training
    model.eval()
    glob, rel, glob_s, rel_s = [], [], [], []
    try:
        for sample in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            out = model(sample["images"].to(device))
            glob.append(out.global_poses.tensor().double().cpu())
            if out.relative_poses is not None:
                rel.append(out.relative_poses.tensor().double().cpu())
            if out.global_log_scale is not None:
                glob_s.append(out.global_log_scale.double().cpu())
            if out.relative_log_scale is not None:
                rel_s.append(out.relative_log_scale.double().cpu())
    finally:
        model.train(was_training)
    return ClipPredictions(
        global_poses=pp.SE3(torch.cat(glob)),
        relative_poses=pp.SE3(torch.cat(rel)) if rel else None,
        global_log_scale=torch.cat(glob_s) if glob_s else None,
        relative_log_scale=torch.cat(rel_s) if rel_s else None,
    )


def _learnt_weights(loss_state: dict[str, torch.Tensor], name: str) -> Weights | None:
    if f"{name}.beta" not in loss_state and f"{name}.gamma" not in loss_state:
        return None  # a per-sample term (model.uncertainty): weights from the predicted scales
    beta, gamma = loss_state[f"{name}.beta"], loss_state[f"{name}.gamma"]
    return (math.exp(-float(beta)), math.exp(-float(gamma)))


def scale_weights(log_scale: torch.Tensor) -> Weights:
    """``(e^-mean s_t, e^-mean s_r)`` over log-scales ``(..., 2)``: one pair of eq. (4) weights."""
    mean = log_scale.reshape(-1, 2).double().mean(0)
    return (math.exp(-float(mean[0])), math.exp(-float(mean[1])))


def frame_weights(log_scale: torch.Tensor) -> torch.Tensor:
    """``e^-s`` for every pose of log-scales ``(..., 2)``: eq. (4) weights per frame or edge."""
    return torch.exp(-log_scale.double())


def resolve_pgo(cfg: Config, pgo: bool | None) -> bool:
    """Whether test-time PGO runs: ``pgo``, or with ``None`` the config's ``pgo.enabled``, whose
    default is on for ``lsg`` ``full`` and off otherwise. ``ValueError`` for PGO without VO."""
    use = pgo if pgo is not None else cfg.pgo.enabled
    if use is None:
        use = cfg.model.switches.test_time_pgo
    if use and cfg.model.name != "lsg":
        raise ValueError(
            f"--pgo: model {cfg.model.name} predicts no relative poses (no VO head); use --no-pgo"
        )
    return bool(use)


def per_frame_weights(cfg: Config) -> bool:
    """Whether eq. (4) weighs each frame and edge by its own predicted scales: the config's
    ``pgo.per_frame_weights``, by default on for a ``model.uncertainty`` model."""
    chosen = cfg.pgo.per_frame_weights
    return cfg.model.uncertainty if chosen is None else bool(chosen and cfg.model.uncertainty)


def pgo_weights(cfg: Config, loss_state: dict[str, Any]) -> tuple[Weights | None, Weights | None]:
    """``(prior_weights, edge_weights)`` of eq. (4) for a run (see the module doc);
    ``loss_state`` is a checkpoint's ``"loss"`` entry. ``None``: from the predicted scales."""
    edge_term = "joint_distance" if "joint_distance.beta" in loss_state else "vo_distance"
    p, e = cfg.pgo.prior_weights, cfg.pgo.edge_weights
    per_frame = per_frame_weights(cfg)

    def learnt(name: str) -> Weights | None:
        return None if per_frame else _learnt_weights(loss_state, name)

    prior = (float(p[0]), float(p[1])) if p else learnt("global_distance")
    edge = (float(e[0]), float(e[1])) if e else learnt(edge_term)
    return prior, edge


def refine_with_pgo(
    clips: ClipPredictions,
    pgo: PGOConfig,
    *,
    prior_weights: GraphWeights | None,
    edge_weights: GraphWeights | None,
    per_frame: bool = False,
) -> tuple[pp.LieTensor, PoseGraphResult]:
    """Eq. (4) over every clip at once (a batch of graphs): SE3 ``(K, N)`` and the LM result,
    with the config's ``pgo`` section (:func:`pose_graph_options`, ``max_iterations``, ``tol``).

    Windows that stop at ``max_iterations`` are counted in the result (and the report)
    rather than warned about one by one. Weights given as ``None`` come from the clips'
    predicted log-scales (:func:`resolve_weights`; per frame and edge with ``per_frame``).
    """
    if clips.relative_poses is None:
        raise ValueError(
            "test-time PGO needs relative poses from a VO head; this model predicts none "
            "(use --no-pgo)"
        )
    prior, edge = resolve_weights(clips, prior_weights, edge_weights, per_frame)
    graph = PoseGraph(
        clips.global_poses,
        clips.relative_poses,
        prior_weights=prior,
        edge_weights=edge,
        **pose_graph_options(pgo),
    )
    poses, result = graph.optimize(max_iterations=pgo.max_iterations, tol=pgo.tol, warn=False)
    return pp.SE3(poses.tensor().detach()), result


def pose_graph_options(pgo: PGOConfig) -> dict[str, Any]:
    """The :class:`~geoloc.geometry.PoseGraph` keywords a ``pgo`` section sets (the weights
    and the solver's ``max_iterations`` / ``tol`` apart)."""
    return {
        "alpha": pgo.alpha,
        "model": pgo.model,
        "robust": pgo.robust,
        "robust_scale": pgo.robust_scale,
    }


def resolve_weights(
    clips: ClipPredictions,
    prior_weights: GraphWeights | None,
    edge_weights: GraphWeights | None,
    per_frame: bool = False,
) -> tuple[GraphWeights, GraphWeights]:
    """The eq. (4) weights used for ``clips``: those given, else from the clips' global (priors)
    or relative (edges) log-scales: ``e^-s`` per frame and edge with ``per_frame`` (tensors
    ``(K, N, 2)``, ``(K, N-1, 2)``), else one pair (:func:`scale_weights`)."""

    def pick(given: GraphWeights | None, scales: torch.Tensor | None, what: str) -> GraphWeights:
        if given is not None:
            return given
        if scales is None:
            raise ValueError(
                f"test-time PGO: no learnt {what} weights and no predicted log-scales to take "
                "them from; set pgo.prior_weights / pgo.edge_weights"
            )
        return frame_weights(scales) if per_frame else scale_weights(scales)

    return (
        pick(prior_weights, clips.global_log_scale, "prior"),
        pick(edge_weights, clips.relative_log_scale, "edge"),
    )


def frame_poses(clip_poses: pp.LieTensor, rows: torch.Tensor) -> pp.LieTensor:
    """SE3 ``(M,)``: frame ``i``'s pose is ``clip_poses[rows[i, 0], rows[i, 1]]`` (``(K, N)``)."""
    return pp.SE3(clip_poses.tensor()[rows[:, 0], rows[:, 1]])


def assemble(
    dataset: ClipDataset, clip_poses: pp.LieTensor, log_scale: torch.Tensor | None = None
) -> dict[str, SequencePrediction]:
    """Pick each frame's pose from ``clip_poses`` ``(K, N)`` by ``dataset.eval_assignment()``,
    and its log-scales from ``log_scale`` ``(K, N, 2)`` when given."""
    out: dict[str, SequencePrediction] = {}
    assignment = dataset.eval_assignment()
    for seq in dataset.sequences:
        rows = assignment[seq.name]
        if rows.shape != (len(seq), 2) or bool((rows < 0).any()):
            raise ValueError(
                f"eval assignment of {seq.name!r} does not cover its {len(seq)} frames"
            )
        out[seq.name] = SequencePrediction(
            name=seq.name,
            poses=frame_poses(clip_poses, rows),
            ground_truth=pp.SE3(seq.poses.tensor().double()),
            stamps=seq.stamps,
            stamp_unit=seq.stamp_unit,
            log_scale=None if log_scale is None else log_scale[rows[:, 0], rows[:, 1]],
        )
    return out


def predict_sequences(
    model: nn.Module, dataset: ClipDataset, *, batch_size: int, device: torch.device | str = "cpu"
) -> dict[str, SequencePrediction]:
    """Every frame's network prediction, without PGO."""
    clips = predict_clips(model, dataset, batch_size=batch_size, device=device)
    return assemble(dataset, clips.global_poses, clips.global_log_scale)
