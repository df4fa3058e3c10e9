"""Predicting every frame of a set of sequences once, with optional test-time PGO (eq. 4).

Conventions: the network runs on the clips of a ``ClipDataset(mode="eval")``; its
``eval_assignment()`` says which ``(clip, slot)`` gives each frame its prediction, so every
frame gets exactly one pose. Poses stay in the dataset's (possibly translation-normalized)
frame here; callers denormalize with ``scene.denormalize``. Test-time PGO refines each clip's
global poses with its own VO edges fixed (:class:`geoloc.geometry.PoseGraph`, model ``"paper"``:
``sum_i D(P_i, P'_i) + alpha sum_i D(P'_{i+1}, P'_i T_{i,i+1})``) before frames are picked.

Weights of eq. (4) (:func:`pgo_weights`): ``pgo.prior_weights`` and ``pgo.edge_weights`` when the
config gives them, else the learnt ones: ``(e^-beta, e^-gamma)`` of ``L_g`` for the priors and of
``L_joint`` (or ``L_vo`` without it) for the edges.

Which function to use: :func:`predict_clips` (raw per-clip outputs); :func:`resolve_pgo` (on or
off), :func:`pgo_weights` and :func:`refine_with_pgo`; :func:`assemble` (per-sequence poses;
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
from geoloc.engine.config import Config
from geoloc.geometry import PoseGraph, PoseGraphResult
from geoloc.io import StampUnit

__all__ = [
    "ClipPredictions",
    "SequencePrediction",
    "assemble",
    "frame_poses",
    "pgo_weights",
    "predict_clips",
    "predict_sequences",
    "refine_with_pgo",
    "resolve_pgo",
]


@dataclass
class ClipPredictions:
    """Per-clip network outputs: ``global_poses`` SE3 ``(K, N)``, ``relative_poses`` ``(K, N-1)``."""

    global_poses: pp.LieTensor
    relative_poses: pp.LieTensor | None


@dataclass
class SequencePrediction:
    """One pose per frame of a sequence, with the ground truth and stamps of those frames."""

    name: str
    poses: pp.LieTensor
    ground_truth: pp.LieTensor
    stamps: torch.Tensor
    stamp_unit: StampUnit


@torch.no_grad()
def predict_clips(
    model: nn.Module, dataset: Dataset, *, batch_size: int, device: torch.device | str = "cpu"
) -> ClipPredictions:
    """Run ``model`` (in eval mode; its mode is restored) over every clip of ``dataset``.

    ``dataset[k]["images"]`` is clip ``k``, ``float32 (N, 3, H, W)`` (a :class:`ClipDataset`).
    """
    was_training = model.training
    model.eval()
    glob, rel = [], []
    try:
        for sample in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            out = model(sample["images"].to(device))
            glob.append(out.global_poses.tensor().double().cpu())
            if out.relative_poses is not None:
                rel.append(out.relative_poses.tensor().double().cpu())
    finally:
        model.train(was_training)
    return ClipPredictions(
        global_poses=pp.SE3(torch.cat(glob)),
        relative_poses=pp.SE3(torch.cat(rel)) if rel else None,
    )


def _learnt_weights(loss_state: dict[str, torch.Tensor], name: str) -> tuple[float, float]:
    beta, gamma = loss_state[f"{name}.beta"], loss_state[f"{name}.gamma"]
    return (math.exp(-float(beta)), math.exp(-float(gamma)))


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


def pgo_weights(
    cfg: Config, loss_state: dict[str, Any]
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(prior_weights, edge_weights)`` of eq. (4) for a run (see the module doc);
    ``loss_state`` is a checkpoint's ``"loss"`` entry."""
    edge_term = "joint_distance" if "joint_distance.beta" in loss_state else "vo_distance"
    p, e = cfg.pgo.prior_weights, cfg.pgo.edge_weights
    prior = (float(p[0]), float(p[1])) if p else _learnt_weights(loss_state, "global_distance")
    edge = (float(e[0]), float(e[1])) if e else _learnt_weights(loss_state, edge_term)
    return prior, edge


def refine_with_pgo(
    clips: ClipPredictions,
    *,
    alpha: float,
    prior_weights: tuple[float, float],
    edge_weights: tuple[float, float],
    model: str = "paper",
    max_iterations: int = 50,
    tol: float | None = None,
    robust: str | None = None,
    robust_scale: float | None = None,
) -> tuple[pp.LieTensor, PoseGraphResult]:
    """Eq. (4) over every clip at once (a batch of graphs): SE3 ``(K, N)`` and the LM result.
    ``robust``, ``robust_scale``: a kernel on the priors (:class:`~geoloc.geometry.PoseGraph`).

    Windows that stop at ``max_iterations`` are counted in the result (and the report)
    rather than warned about one by one.
    """
    if clips.relative_poses is None:
        raise ValueError(
            "test-time PGO needs relative poses from a VO head; this model predicts none "
            "(use --no-pgo)"
        )
    graph = PoseGraph(
        clips.global_poses,
        clips.relative_poses,
        alpha=alpha,
        model=model,
        prior_weights=prior_weights,
        edge_weights=edge_weights,
        robust=robust,
        robust_scale=robust_scale,
    )
    poses, result = graph.optimize(max_iterations=max_iterations, tol=tol, warn=False)
    return pp.SE3(poses.tensor().detach()), result


def frame_poses(clip_poses: pp.LieTensor, rows: torch.Tensor) -> pp.LieTensor:
    """SE3 ``(M,)``: frame ``i``'s pose is ``clip_poses[rows[i, 0], rows[i, 1]]`` (``(K, N)``)."""
    return pp.SE3(clip_poses.tensor()[rows[:, 0], rows[:, 1]])


def assemble(dataset: ClipDataset, clip_poses: pp.LieTensor) -> dict[str, SequencePrediction]:
    """Pick each frame's pose from ``clip_poses`` ``(K, N)`` by ``dataset.eval_assignment()``."""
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
        )
    return out


def predict_sequences(
    model: nn.Module, dataset: ClipDataset, *, batch_size: int, device: torch.device | str = "cpu"
) -> dict[str, SequencePrediction]:
    """Every frame's network prediction, without PGO."""
    clips = predict_clips(model, dataset, batch_size=batch_size, device=device)
    return assemble(dataset, clips.global_poses)
