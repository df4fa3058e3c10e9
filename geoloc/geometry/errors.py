"""Pose errors as the relocalization benchmarks report them.

Translation error ``|t_pred - t_gt|`` (metres); rotation error
``2 arccos |<q_pred, q_gt>|`` in degrees, computed as ``2 atan2(|v|, |w|)`` of the quaternion
``q_pred^* q_gt = (v, w)``, which is the same angle but exact for small errors.
7-Scenes and Cambridge report medians and RobotCar means; :func:`error_summary` gives both.
"""

from __future__ import annotations

import pypose as pp
import torch

from geoloc.geometry._validate import check_same_batch, pose_data
from geoloc.geometry.quaternion import (
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_normalize,
)

__all__ = ["error_summary", "pose_errors", "rotation_angle_deg"]


def rotation_angle_deg(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
    """Angle in degrees of the rotation between unit quaternions ``(..., 4)``, in ``[0, 180]``.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import rotation_angle_deg
        >>> s = math.sqrt(0.5)
        >>> identity, quarter = torch.tensor([0, 0, 0, 1.0]), torch.tensor([s, 0, 0, s])
        >>> round(float(rotation_angle_deg(identity, quarter)), 4)
        90.0
        >>> round(float(rotation_angle_deg(quarter, -quarter)), 4)  # q and -q: one rotation
        0.0
    """
    d = quaternion_multiply(
        quaternion_conjugate(quaternion_normalize(q_a)), quaternion_normalize(q_b)
    )
    s = torch.linalg.vector_norm(d[..., :3], dim=-1)
    return torch.rad2deg(2 * torch.atan2(s, d[..., 3].abs()))


def pose_errors(P_pred: pp.LieTensor, P_gt: pp.LieTensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(translation_m, rotation_deg)``, each of the batch shape of the inputs.

    Examples:
        >>> import math, torch
        >>> from geoloc.geometry import logq_to_pose, pose_errors
        >>> gt = logq_to_pose(torch.zeros(6))
        >>> pred = logq_to_pose(torch.tensor([0.3, 0.4, 0, 0, 0, math.pi / 36]))  # 10 deg about z
        >>> t_err, r_err = pose_errors(pred, gt)
        >>> round(float(t_err), 6), round(float(r_err), 4)
        (0.5, 10.0)
    """
    a, b = pose_data(P_pred, "P_pred"), pose_data(P_gt, "P_gt")
    check_same_batch(a, b, "P_pred", "P_gt")
    t_err = torch.linalg.vector_norm(a[..., :3] - b[..., :3], dim=-1)
    return t_err, rotation_angle_deg(a[..., 3:], b[..., 3:])


def error_summary(
    translation_m: torch.Tensor,
    rotation_deg: torch.Tensor,
    thresholds: tuple[tuple[float, float], ...] = (
        (0.05, 5.0),
        (0.10, 10.0),
        (0.25, 2.0),
        (0.5, 5.0),
        (5.0, 10.0),
    ),
) -> dict[str, object]:
    """Median and mean of both errors plus recall at ``(metres, degrees)`` thresholds.

    Recall names are like ``"5cm_5deg"`` or ``"5m_10deg"``. ``median_max_cm_deg`` and
    ``mean_max_cm_deg`` summarize the per-frame ``max(100 t, r)``, the larger of the
    translation error in centimetres and the rotation error in degrees (recent 7-Scenes
    evaluations; the fraction of frames with it at most 5 is the 5 cm / 5 deg recall).
    A frame that has no estimate counts with infinite errors: it fails every threshold and
    makes the means infinite, and the medians when it is among the middle values.

    Examples:
        >>> import torch
        >>> from geoloc.geometry import error_summary
        >>> s = error_summary(torch.tensor([0.02, 0.04, 0.2, 1.0]), torch.tensor([1.0, 6.0, 2.0, 3.0]))
        >>> s["frames"], round(s["median_translation_m"], 6), s["recall"]["5cm_5deg"]
        (4, 0.12, 0.25)
    """
    t = translation_m.detach().double().flatten().cpu()
    r = rotation_deg.detach().double().flatten().cpu()
    if t.numel() == 0:
        raise ValueError("error_summary: no frames to summarize")

    def label(m: float, d: float) -> str:
        dist = f"{round(m * 100):d}cm" if m < 1 else f"{m:g}m"
        return f"{dist}_{d:g}deg"

    def median(x: torch.Tensor) -> float:
        # The true median (mean of the two middle values for even counts), as numpy and evo report.
        if bool(torch.isfinite(x).all()):
            return float(torch.quantile(x, 0.5))
        middle = x.sort().values[(x.numel() - 1) // 2 : x.numel() // 2 + 1]
        return float(middle.mean())  # quantile's interpolation would give inf - inf = nan

    max_cm_deg = torch.maximum(100 * t, r)
    return {
        "frames": int(t.numel()),
        "median_translation_m": median(t),
        "median_rotation_deg": median(r),
        "mean_translation_m": float(t.mean()),
        "mean_rotation_deg": float(r.mean()),
        "median_max_cm_deg": median(max_cm_deg),
        "mean_max_cm_deg": float(max_cm_deg.mean()),
        "recall": {
            label(m, d): float(((t <= m) & (r <= d)).double().mean()) for m, d in thresholds
        },
    }
