"""Per-frame uncertainty in metres and degrees, and whether it is calibrated.

The scales are a model's predicted per-frame uncertainty in metres and degrees
(:func:`geoloc.runtime.scales.frame_scales`, which states what they mean).

Calibration (:func:`calibration`) compares those scales with the frames' errors:

- ``coverage``: the fraction of frames whose residual is within ``k`` scales, ``k = 1, 2`` (the
  1-sigma and 2-sigma equivalents), against the nominal ``1 - e^-k`` (63.2 %, 86.5 %): the loss
  is the likelihood of an exponential residual of mean ``b`` (``|x|`` of a Laplace ``x`` of
  scale ``b``). The residual is the quantity the scale predicts, the L1 norms above
  (:func:`l1_residuals`); higher than nominal means the scales are too large.
- ``sparsification``: the median error of the most confident ``x %`` of the frames,
  ``x = 10, 20, ..., 100`` (smallest scales first; frames of equal scale are kept or dropped
  together, so a constant predictor keeps every frame: the *random* curve, the overall median),
  beside the *oracle* curve (frames sorted by their own error). ``ause`` is the mean over the
  ten points of ``curve - oracle`` (0 for a perfect ranking), ``ause_random`` the same for the
  random curve; both in metres or degrees.
- ``spearman``: rank correlation of scale and error (``None`` when either is constant).

Sparsification and Spearman use the reported errors (``|t_hat - t|`` metres, rotation angle
degrees, :func:`geoloc.evaluation.metrics.frame_errors`).

Which function to use: :func:`l1_residuals`,
:func:`calibration` (one kind of error), :func:`uncertainty_summary` (both, as ``metrics.json``
holds them under ``uncertainty``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pypose as pp
import torch

from geoloc.geometry import pose_to_logq

__all__ = [
    "FRACTIONS",
    "NOMINAL_COVERAGE",
    "calibration",
    "l1_residuals",
    "sparsification",
    "spearman",
    "uncertainty_summary",
]

#: the sparsification curve's fractions of frames kept, most confident first
FRACTIONS: tuple[float, ...] = tuple(k / 10 for k in range(1, 11))

#: ``k`` scales -> the fraction of an exponential residual within them, ``1 - e^-k``
NOMINAL_COVERAGE: dict[str, float] = {"1": 1 - math.exp(-1.0), "2": 1 - math.exp(-2.0)}

_DEG = 180.0 / math.pi


def l1_residuals(pred: pp.LieTensor, gt: pp.LieTensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(|t_hat - t|_1 metres, 2 |w_hat - w|_1 degrees)`` per frame of denormalized poses."""
    a = pose_to_logq(pp.SE3(pred.tensor().double()))
    b = pose_to_logq(pp.SE3(gt.tensor().double()))
    d = (a - b).abs()
    return d[..., :3].sum(-1), 2 * d[..., 3:].sum(-1) * _DEG


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks from 1, ties given their mean rank."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.arange(1, len(x) + 1)
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return (sums / counts)[inverse]


def spearman(scale: np.ndarray, error: np.ndarray) -> float | None:
    """Spearman's rank correlation of two arrays; ``None`` when either is constant."""
    a, b = _ranks(np.asarray(scale, float)), _ranks(np.asarray(error, float))
    if a.std() == 0 or b.std() == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def _kept_medians(order_key: np.ndarray, error: np.ndarray) -> list[float]:
    """Median error of the frames whose key is at most the key of the ``ceil(x M)``-th
    smallest, for each fraction ``x`` (ties kept together)."""
    sorted_keys = np.sort(order_key)
    out = []
    for x in FRACTIONS:
        threshold = sorted_keys[max(math.ceil(x * len(error) - 1e-9), 1) - 1]
        out.append(float(np.median(error[order_key <= threshold])))
    return out


def sparsification(scale: np.ndarray, error: np.ndarray) -> dict[str, Any]:
    """The sparsification curve of ``scale`` for ``error``, the oracle's, and their areas."""
    scale, error = np.asarray(scale, float), np.asarray(error, float)
    if scale.shape != error.shape or scale.ndim != 1 or len(scale) == 0:
        raise ValueError(
            f"sparsification: need one scale per error, got {scale.shape} and {error.shape}"
        )
    curve = _kept_medians(scale, error)
    oracle = _kept_medians(error, error)
    random = float(np.median(error))
    return {
        "fractions": list(FRACTIONS),
        "curve": curve,
        "oracle": oracle,
        "random": random,
        "ause": float(np.mean(np.subtract(curve, oracle))),
        "ause_random": float(np.mean(random - np.asarray(oracle))),
    }


def calibration(scale: np.ndarray, residual: np.ndarray, error: np.ndarray) -> dict[str, Any]:
    """Coverage of ``residual`` within 1 and 2 ``scale`` (with the nominal values), the
    sparsification of ``error`` by ``scale`` and their Spearman correlation (module doc)."""
    scale, residual = np.asarray(scale, float), np.asarray(residual, float)
    return {
        "median_scale": float(np.median(scale)),
        "coverage": {k: float(np.mean(residual <= float(k) * scale)) for k in NOMINAL_COVERAGE},
        "nominal_coverage": dict(NOMINAL_COVERAGE),
        "sparsification": sparsification(scale, error),
        "spearman": spearman(scale, error),
    }


def uncertainty_summary(
    scales: tuple[torch.Tensor, torch.Tensor],
    residuals: tuple[torch.Tensor, torch.Tensor],
    errors: tuple[torch.Tensor, torch.Tensor],
) -> dict[str, Any]:
    """``{"translation": calibration(...), "rotation": calibration(...)}`` over frames, each
    argument a ``(translation, rotation)`` pair of per-frame tensors (metres, degrees)."""
    return {
        kind: calibration(
            scales[i].numpy().ravel(), residuals[i].numpy().ravel(), errors[i].numpy().ravel()
        )
        for i, kind in enumerate(("translation", "rotation"))
    }
