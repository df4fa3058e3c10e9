"""Per-frame uncertainty in metres and degrees, from a model's predicted log-scales.

A model trained with ``model.uncertainty`` predicts log-scales ``[s_t, s_r]`` per pose
(:mod:`geoloc.models.heads`): under its loss (:func:`geoloc.geometry.heteroscedastic_distance`)
``e^{s_t}`` is the expected ``|t_hat - t|_1`` of the *normalized* translation and ``e^{s_r}``
that of ``|w_hat - w|_1`` of the log quaternion. In user units:

- translation scale ``b_t = e^{s_t} * sigma`` metres, ``sigma`` the translation normalization's
  standard deviation (the mean of its three axes; ``1`` when translations are not normalized),
  so ``b_t`` is the expected ``|t_hat - t|_1`` in metres (exactly so for one scale for all axes);
- rotation scale ``b_r = 2 e^{s_r}`` in degrees (``180 / pi`` per radian): the log quaternion is
  half the rotation vector, so ``b_r`` is the expected ``|dw|_1`` of the rotation vector.

Whether they are calibrated is :mod:`geoloc.evaluation.calibration`'s question.
Which function to use: :func:`frame_scales`.
"""

from __future__ import annotations

import math

import torch

__all__ = ["frame_scales"]

_DEG = 180.0 / math.pi


def frame_scales(
    log_scale: torch.Tensor, translation_std: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(b_t metres, b_r degrees)`` float64 ``(...)`` from log-scales ``(..., 2)`` (module doc)."""
    s = log_scale.detach().double().cpu()
    sigma = 1.0 if translation_std is None else float(translation_std.double().mean())
    return torch.exp(s[..., 0]) * sigma, 2 * torch.exp(s[..., 1]) * _DEG
