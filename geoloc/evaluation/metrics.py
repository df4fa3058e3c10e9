"""Relocalization metrics over test sequences, computed in float64 through the geometry layer.

Per frame: translation error ``|t_pred - t_gt|`` (metres) and rotation error
``2 arccos |<q_pred, q_gt>|`` (degrees), from :func:`geoloc.geometry.pose_errors` on
denormalized camera-to-world poses. Summaries (:func:`geoloc.geometry.error_summary`):
``frames``, median and mean of both errors, and ``recall`` (fraction of frames within both
thresholds, names like ``"5cm_5deg"``), over all frames of all sequences and per sequence
under ``sequences``. These equal evo's APE (``translation_part`` and ``rotation_angle_deg``,
no alignment) on the written TUM files; a test checks it.

Which function to use: :func:`frame_errors` for one sequence, :func:`summarize` for a run.
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry import error_summary, pose_errors

__all__ = ["frame_errors", "summarize"]


def frame_errors(pred: pp.LieTensor, gt: pp.LieTensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(translation_m, rotation_deg)`` float64 per frame of one sequence."""
    return pose_errors(pp.SE3(pred.tensor().double()), pp.SE3(gt.tensor().double()))


def summarize(errors: dict[str, tuple[torch.Tensor, torch.Tensor]]) -> dict[str, object]:
    """Overall summary plus ``sequences`` (name -> summary) from per-sequence frame errors."""
    if not errors:
        raise ValueError("summarize: no sequences")
    t = torch.cat([e[0].flatten() for e in errors.values()])
    r = torch.cat([e[1].flatten() for e in errors.values()])
    out = error_summary(t, r)
    out["sequences"] = {name: error_summary(et, er) for name, (et, er) in errors.items()}
    return out
