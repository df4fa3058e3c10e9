"""Inference export of a model as a ``torch.export`` program (no Python model code needed).

Conventions:

- The exported graph takes the clip ``(B, N, 3, H, W)`` and returns the raw head outputs:
  ``(global_logq,)`` for PoseNet / MapNet, ``(global_logq, relative_logq)`` for SeqRelocNet.
  ``N``, ``H`` and ``W`` are fixed to the example's (the VO recurrence is unrolled over
  ``N - 1`` steps); the batch size is dynamic when ``dynamic_batch=True``.
- The model must be in eval mode (BatchNorm running statistics, no dropout): exporting a
  training-mode model is refused rather than silently switched.
- :func:`run_exported` turns the outputs into a :class:`PoseOutput` through
  :func:`geoloc.geometry.logq_to_pose`, so eager and exported models give the same record.

Which function to use: :func:`export_model`, then :func:`save_exported` (atomic ``.pt2``
write) / :func:`load_exported`, and :func:`run_exported` to predict.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from geoloc.io import atomic_open
from geoloc.models.inputs import check_clip
from geoloc.models.output import PoseOutput, make_output
from geoloc.models.posenet import PoseNet
from geoloc.models.seqreloc import SeqRelocNet

__all__ = ["export_model", "load_exported", "run_exported", "save_exported"]


class _RawOutputs(nn.Module):
    """The model's tensor outputs only (LieTensors cannot be traced by ``torch.export``)."""

    def __init__(self, model: PoseNet | SeqRelocNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, clip: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if isinstance(self.model, SeqRelocNet):
            global_logq, relative_logq, _ = self.model.forward_logq(clip)
            return global_logq, relative_logq
        return (self.model.forward_logq(clip),)


def export_model(
    model: PoseNet | SeqRelocNet, example_clip: torch.Tensor, *, dynamic_batch: bool = True
) -> torch.export.ExportedProgram:
    """Export ``model`` (eval mode) traced on ``example_clip`` ``(B, N, 3, H, W)``."""
    if model.training:
        raise ValueError("export_model: the model is in training mode; call model.eval() first")
    check_clip(example_clip, min_frames=2 if isinstance(model, SeqRelocNet) else 1)
    dynamic_shapes = None
    if dynamic_batch:
        dynamic_shapes = {"clip": {0: torch.export.Dim("batch", min=1, max=4096)}}
    with torch.no_grad():
        return torch.export.export(
            _RawOutputs(model), (example_clip,), dynamic_shapes=dynamic_shapes
        )


def save_exported(program: torch.export.ExportedProgram, path: str | os.PathLike) -> Path:
    """Write ``program`` to ``path`` (``.pt2``) atomically (:func:`geoloc.io.atomic_open`)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"save_exported: folder {path.parent} does not exist")
    with atomic_open(path, "wb") as f:
        torch.export.save(program, f)
    return path


def load_exported(path: str | os.PathLike) -> torch.export.ExportedProgram:
    """Read a program written by :func:`save_exported`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_exported: {path} does not exist")
    return torch.export.load(path)


def run_exported(program: torch.export.ExportedProgram, clip: torch.Tensor) -> PoseOutput:
    """Run an exported model on ``clip`` and wrap its outputs as a :class:`PoseOutput`."""
    check_clip(clip)
    with torch.no_grad():
        outputs = program.module()(clip)
    return make_output(*outputs)
