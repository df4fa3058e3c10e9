"""Pick the map frames to match a query against: those near its prior pose.

A map frame's distance to the prior combines the camera centres' distance ``d`` (metres) and
the angle ``a`` between their viewing directions (the cameras' ``+z`` axes, degrees):
``d / radius_m + a / angle_deg``. Frames looking more than ``max_angle_deg`` away are never
taken (they see other surfaces); of the rest the ``frames`` nearest are. With the prior's
uncertainty (``prior_scale = (sigma_t metres, sigma_r degrees)``), ``radius_m`` and
``angle_deg`` grow to ``2 sigma`` where that is larger, so that an uncertain prior looks
further.

Which function to use: :func:`nearest_frames`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pypose as pp
import torch

from geoloc.geometry import direction_angles_deg, viewing_directions
from geoloc.mapping.store import SceneMap

__all__ = ["RetrievalOptions", "nearest_frames", "viewing_geometry"]


@dataclass(frozen=True)
class RetrievalOptions:
    """Which map frames a query is matched against (the module doc gives the distance).

    Attributes:
        frames: how many of the nearest map frames.
        radius_m, angle_deg: the units of distance and of viewing angle in the score.
        max_angle_deg: map frames looking further away than this are never taken.
    """

    frames: int = 5
    radius_m: float = 0.5
    angle_deg: float = 20.0
    max_angle_deg: float = 60.0


def viewing_geometry(scene_map: SceneMap) -> tuple[np.ndarray, np.ndarray]:
    """The map frames' camera centres ``(F, 3)`` and unit viewing directions ``(F, 3)``."""
    P = scene_map.pose_tensor()
    return P.translation().numpy(), viewing_directions(P).numpy()


def nearest_frames(
    centres: np.ndarray,
    directions: np.ndarray,
    prior: pp.LieTensor,
    options: RetrievalOptions,
    prior_scale: tuple[float, float] | None = None,
) -> np.ndarray:
    """Indices of the map frames to match, nearest first; ``prior`` is the query's SE3
    camera-to-world pose (float64)."""
    radius, angle = options.radius_m, options.angle_deg
    if prior_scale is not None:
        radius = max(radius, 2.0 * float(prior_scale[0]))
        angle = max(angle, 2.0 * float(prior_scale[1]))
    d = np.linalg.norm(centres - prior.translation().numpy(), axis=1)
    a = direction_angles_deg(torch.from_numpy(directions), viewing_directions(prior)).numpy()
    score = d / radius + a / angle
    score[a > max(options.max_angle_deg, angle)] = np.inf
    k = min(options.frames, int(np.isfinite(score).sum()))
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    best = np.argpartition(score, k - 1)[:k]
    return best[np.argsort(score[best])]
